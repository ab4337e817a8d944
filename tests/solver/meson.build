# tests for solver/
#
# stability: degenerate inputs give a finite documented result or a clear error.
# properties: monotone reference, fast vs reference, orthonormal merge, exact
# recovery, weighted LS against an independent long-double solve.
solver_tests = {
  'wlra-stability' : 'stability',
  'wlra-properties' : 'properties',
  'merge' : 'properties',
  'metrics' : 'unit',
  'logbasis' : 'properties',
  'logmux' : 'stability',
  'logfile' : 'unit',
  'logest' : 'unit',
  'recon-stability' : 'stability',
  'recon-properties' : 'properties',
  'noise-floor' : 'unit',
  'wlra-split' : 'unit',
}
foreach t, suite : solver_tests
  test(t, executable('test-' + t, 'test-' + t + '.c',
      include_directories : test_inc,
      dependencies : solver_dep),
    suite : suite, timeout : 300)
endforeach

# held-out leather (needs sim/): see test-heldout.c
test('heldout-leather', executable('test-heldout', 'test-heldout.c',
    include_directories : test_inc,
    dependencies : [solver_dep, sim_dep]),
  suite : 'properties', timeout : 600)
test('train-threads', executable('test-train-threads', 'test-train-threads.c',
    include_directories : test_inc,
    dependencies : [solver_dep, sim_dep, patterns_dep]),
  suite : 'properties', timeout : 300)
# dirty measured data (issue 24): see test-dirty.c
test('dirty', executable('test-dirty', 'test-dirty.c',
    include_directories : test_inc,
    dependencies : [solver_dep, sim_dep]),
  suite : 'properties', timeout : 600)

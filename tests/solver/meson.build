# tests for solver/ (owner: solver; metrics and logbasis entries by their author)
#
# stability: degenerate inputs give a finite documented result or a clear error.
# properties: monotone reference, fast vs reference, orthonormal merge, exact
# recovery, weighted LS against an independent long-double solve.
fs = import('fs')
solver_tests = {
  'wlra-stability' : 'stability',
  'wlra-properties' : 'properties',
  'merge' : 'properties',
}
foreach t, suite : solver_tests
  test(t, executable('test-' + t, 'test-' + t + '.c',
      include_directories : test_inc,
      dependencies : solver_dep),
    suite : suite, timeout : 300)
endforeach

# metrics / log-SVD baseline (written by the metrics engineer)
foreach t, suite : {'metrics' : 'unit', 'logbasis' : 'properties'}
  if fs.exists('test-' + t + '.c')
    test(t, executable('test-' + t, 'test-' + t + '.c',
        include_directories : test_inc,
        dependencies : solver_dep),
      suite : suite, timeout : 120)
  endif
endforeach

# held-out leather (needs sim/): see test-heldout.c
if is_variable('sim_dep')
  test('heldout-leather', executable('test-heldout', 'test-heldout.c',
      include_directories : test_inc,
      dependencies : [solver_dep, sim_dep]),
    suite : 'properties', timeout : 600)
endif

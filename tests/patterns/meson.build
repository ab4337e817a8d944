# tests for patterns/ (plan: the exposure and timing hooks of schedules)
#
# unit: S-matrix identities and κ against an independent SVD, K-limited row
# weights, κ of a selection against dgesvd, argument errors.
# properties: fast selection against the paper's exchange at equal time,
# duplicated candidates, n_s*n_cam < d, time limit.
# design: the expected error against Monte Carlo, the camera's row noise by
# hand, the Bayesian design against random and the κ design.
patterns_tests = {
  'codes' : 'unit',
  'select-unit' : 'unit',
  'select-properties' : 'properties',
  'select-relative' : 'properties',
  'schedule' : 'unit',
  'plan' : 'unit',
  'design' : 'unit',
}
foreach t, suite : patterns_tests
  test(t, executable('test-' + t, 'test-' + t + '.c',
      include_directories : test_inc,
      dependencies : patterns_dep),
    suite : suite, timeout : 300)
endforeach

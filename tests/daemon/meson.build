# tests for daemon/'s scan executor, solver thread and spool, in process on
# the sim rig at `tiny` (test-scan.c lists the cases). The REST-level tests
# are the API's. Suite daemon; each case is its own process.
test_scan_exe = executable('test-scan', 'test-scan.c',
  include_directories : test_inc,
  dependencies : [btfd_scan_dep, sim_dep])
foreach c : ['full', 'pause', 'pause-now', 'stop', 'abort', 'lost', 'unrecorded',
             'timeout', 'corrupt', 'overflow', 'early', 'crash', 'badspec']
  test('scan-' + c, test_scan_exe, args : [c], suite : 'daemon', timeout : 120)
endforeach

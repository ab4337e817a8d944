# tests for daemon/'s scan executor, solver thread and spool, in process on
# the sim rig at `tiny` (test-scan.c lists the cases). The REST-level tests
# are the API's. Suite daemon; each case is its own process.
test_scan_exe = executable('test-scan', 'test-scan.c',
  include_directories : test_inc,
  dependencies : [btfd_scan_dep, sim_dep])
foreach c : ['full', 'pause', 'pause-now', 'stop', 'abort', 'lost', 'unrecorded',
             'timeout', 'corrupt', 'overtemp', 'blip', 'overflow', 'early', 'crash', 'badspec']
  test('scan-' + c, test_scan_exe, args : [c], suite : 'daemon', timeout : 120)
endforeach

# REST-level tests: btfd started as a real process on a free loopback port
# (lib.sh), driven with curl; the truth helper judges results independently.
test_api_truth = executable('test-api-truth', 'test-api-truth.c',
  include_directories : [top_inc, test_inc],
  dependencies : [core_dep, sim_dep, solver_dep, openblas_dep])
# preview.png's labelled grid against the layout worked out by hand
test('preview', executable('test-preview', 'test-preview.c',
       include_directories : test_inc, dependencies : [btfd_scan_dep, png_dep]),
     suite : 'unit', timeout : 60)
foreach t : ['scan', 'control', 'crash', 'faults', 'input', 'load', 'defaults', 'openapi']
  test('api-' + t, find_program('test-api-' + t + '.sh'),
       args : [btfd_exe, test_api_truth,
               meson.project_source_root() / 'daemon' / 'btfd.conf'],
       suite : 'daemon', timeout : 180)
endforeach
foreach t : ['client', 'finalfit', 'expo', 'classes', 'fallback']
  test('api-' + t, find_program('test-api-' + t + '.sh'),
       args : [btfd_exe, test_api_truth,
               meson.project_source_root() / 'daemon' / 'btfd.conf', btf_exe],
       suite : 'daemon', timeout : 180)
endforeach
test('api-store', executable('test-api-store', 'test-api-store.c',
       '../../daemon/store.c',
       include_directories : [top_inc, test_inc],
       dependencies : [btfd_scan_dep, sqlite_dep]),
     suite : 'daemon', timeout : 60)
test('api-config', executable('test-api-config', 'test-api-config.c',
       '../../daemon/config.c',
       include_directories : [top_inc, test_inc],
       dependencies : [drivers_dep, patterns_dep, inih_dep]),
     args : [meson.project_source_root() / 'daemon' / 'btfd.conf'],
     suite : 'daemon', timeout : 30)

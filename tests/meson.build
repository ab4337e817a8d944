# Tests by suite (meson test --suite NAME): unit, stability, properties, ...
# Every test is its own process; meson's timeout bounds it.
test_inc = include_directories('.')

# The sanitizer setup: in a build configured with -Db_sanitize=address,undefined
# (scripts/test runs it in build-asan), `meson test --setup asan` runs with
# AddressSanitizer, LeakSanitizer and UBSan stopping at the first report.
# allocator_may_return_null: test-alloc asks for impossible sizes and wants
# NULL back, as malloc gives it. Deadlines scale by timeout_multiplier. The
# suite 'preload' is left out: those tests run under umockdev-run, whose
# LD_PRELOAD library must load before ASan's runtime, which ASan refuses
# ("ASan runtime does not come first in initial library list").
add_test_setup('asan',
  env : ['ASAN_OPTIONS=detect_leaks=1:allocator_may_return_null=1:halt_on_error=1:abort_on_error=0',
         'UBSAN_OPTIONS=halt_on_error=1:print_stacktrace=1',
         # fontconfig's one pattern per process under cairo's text (lsan.supp)
         'LSAN_OPTIONS=suppressions=' + meson.project_source_root() / 'tests' / 'lsan.supp' +
         ':print_suppressions=0'],
  timeout_multiplier : 5,
  exclude_suites : ['preload'])
subdir('core')
subdir('model')
subdir('solver')
subdir('sim')
subdir('drivers')
subdir('daemon')
subdir('console')
subdir('patterns')
subdir('tools')
subdir('systemd')
subdir('e2e')

# includes point only down docs/architecture.md's table
test('layers', find_program('check-layers.sh'), args : [meson.project_source_root()],
     suite : 'unit', timeout : 30)
test('layers-fails', find_program('check-layers-fails.sh'), args : [meson.project_source_root()],
     suite : 'unit', timeout : 60)

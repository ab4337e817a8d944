# tests for core/ (owner: core)
# Each test is its own executable; temp files go under $TMPDIR (or /tmp) and
# are removed at the end. test-factor also runs exrheader (package openexr)
# on what it wrote; without exrheader that one test is skipped (exit 77).
exrheader = find_program('exrheader', required : false)

foreach t : ['rig', 'half', 'store', 'factor', 'import', 'frames', 'image', 'alloc', 'parse']
  exe = executable('test-' + t, 'test-' + t + '.c',
    include_directories : test_inc,
    dependencies : core_dep)
  test(t, exe, suite : 'unit', timeout : 120)
endforeach

test('factor-exrheader', executable('test-factor-exrheader', 'test-factor.c',
    c_args : ['-DBTF_TEST_EXRHEADER'],
    include_directories : test_inc,
    dependencies : core_dep),
  args : [exrheader.found() ? exrheader.full_path() : ''],
  suite : 'unit', timeout : 60)

test('frames-exrheader', executable('test-frames-exrheader', 'test-frames.c',
    c_args : ['-DBTF_TEST_EXRHEADER'],
    include_directories : test_inc,
    dependencies : core_dep),
  args : [exrheader.found() ? exrheader.full_path() : ''],
  suite : 'unit', timeout : 60)

# inspection, and with the btf command line what btf info and btf train say
test('inspect', executable('test-inspect', 'test-inspect.c',
    include_directories : test_inc,
    dependencies : core_dep),
  args : [btf_exe], suite : 'unit', timeout : 120)

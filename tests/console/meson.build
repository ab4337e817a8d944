# The operator console in headless Chromium (Selenium): btfd as a real
# process, the page used as an operator would, outcomes read from the REST
# API and the independent judge. Screenshots land in screens/.
test('console', find_program('test-console.py'),
     args : [btfd_exe, test_api_truth, meson.current_build_dir() / 'screens'],
     suite : 'console', timeout : 300)

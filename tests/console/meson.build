# The operator console in headless Chromium (Selenium): btfd as a real
# process, the page used as an operator would, outcomes read from the REST
# API and the independent judge. Screenshots land in screens/.
console_args = [btfd_exe, test_api_truth, meson.current_build_dir() / 'screens']
if is_variable('btf_emu_exe')
  console_args += [btf_emu_exe]  # the alarm case: btf-emu plays the dome
endif
test('console', find_program('test-console.py'), args : console_args,
     suite : 'console', timeout : 300)

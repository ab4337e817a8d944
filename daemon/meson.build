# daemon/: the scan executor, solver thread and frame spool (btfd_scan), which
# the btfd executable links; the REST side (main.c, http.c, store.c) adds its
# sources below.
btfd_scan_lib = static_library('btfd_scan',
  'scan.c', 'executor.c', 'solver-thread.c', 'spool.c', 'switch.c', 'fallback.c', 'preview.c',
  include_directories : top_inc,
  dependencies : [core_dep, solver_dep, patterns_dep, drivers_dep, jansson_dep, cairo_dep,
                  thread_dep, m_dep])
btfd_scan_dep = declare_dependency(link_with : btfd_scan_lib,
  include_directories : top_inc,
  dependencies : [core_dep, solver_dep, patterns_dep, drivers_dep, jansson_dep, cairo_dep,
                  thread_dep, m_dep])

# btfd itself (REST, job store, dispatcher, defaults, systemd protocol).
microhttpd_dep = dependency('libmicrohttpd')
sqlite_dep = dependency('sqlite3')
systemd_dep = dependency('libsystemd')
btfd_exe = executable('btfd',
  'main.c', 'config.c', 'store.c', 'http.c', 'http-events.c', 'http-scans.c', 'http-admin.c', 'console.c', 'view.c', 'queue.c', 'defaults.c', 'classes.c',
  include_directories : top_inc,
  dependencies : [btfd_scan_dep, simscan_dep, drivers_dep, patterns_dep, solver_dep, sim_dep, config_dep,
                  core_dep, microhttpd_dep, sqlite_dep, jansson_dep, inih_dep, systemd_dep,
                  openblas_dep, thread_dep, m_dep],
  install : true, install_dir : get_option('sbindir'))
install_data('btfd.conf', install_dir : get_option('sysconfdir') / 'btfd')
subdir('console')

# benchmarks: programs that print ratios; built, never run by meson test
bench_wlra = executable('bench-wlra', 'wlra.c',
  dependencies : solver_dep,
  build_by_default : true)
bench_merge = executable('bench-merge', 'merge.c',
  dependencies : [solver_dep, sim_dep],
  build_by_default : true)
bench_recon = executable('bench-recon', 'recon.c',
  dependencies : [solver_dep, patterns_dep],
  build_by_default : true)
bench_logmux = executable('bench-logmux', 'logmux.c',
  dependencies : [solver_dep, patterns_dep],
  build_by_default : true)
bench_select = executable('bench-select', 'select.c',
  dependencies : patterns_dep,
  build_by_default : true)
bench_rig = executable('bench-rig', 'rig.c',
  dependencies : drivers_dep,
  build_by_default : true)
bench_scan = executable('bench-scan', 'scan.c',
  dependencies : [btfd_scan_dep, sim_dep],
  build_by_default : true)
bench_daemon = executable('bench-daemon', 'daemon.c',
  dependencies : [dependency('libcurl'), jansson_dep, thread_dep],
  build_by_default : true)
# Hardware round trips on loopback peers (btf-emu, fake GigE cameras).
if modbus_dep.found()
  executable('bench-modbus', 'modbus.c', dependencies : drivers_dep, build_by_default : true)
endif
if aravis_dep.found()
  executable('bench-aravis', 'aravis.c', dependencies : drivers_dep, build_by_default : true)
endif

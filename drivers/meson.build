# drivers/: the rig interface (rig.h), its composer and backends. The
# simulator and the fault shim need nothing beyond core, sim and config;
# hardware backends join here behind their meson features.
drivers_lib = static_library('btfdrivers', 'rig.c', 'rig-sim.c', 'rig-fault.c',
  include_directories : top_inc,
  dependencies : [core_dep, sim_dep, config_dep, m_dep, thread_dep])
drivers_dep = declare_dependency(link_with : drivers_lib, include_directories : top_inc,
  dependencies : [core_dep, sim_dep, config_dep, m_dep, thread_dep])

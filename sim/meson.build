# sim/: synthetic material database (see sim/README.md).
sim_lib = static_library('btfsim',
  'material.c', 'render.c', 'db.c', 'camera.c', 'exposure.c', 'timing.c', 'frame.c',
  'outside.c',
  include_directories : top_inc,
  dependencies : [core_dep, jansson_dep, openblas_dep, m_dep, thread_dep])
sim_dep = declare_dependency(link_with : sim_lib, include_directories : top_inc,
  dependencies : [core_dep, m_dep, thread_dep])

# simscan.c: a simulated sample through a schedule and btfd's final fit,
# and the estimate's calibration (sim/simscan.h). A library of its own
# since it needs the solver and the patterns, which the renderer does not.
simscan_lib = static_library('btfsimscan', 'simscan.c',
  include_directories : top_inc,
  dependencies : [sim_dep, solver_dep, patterns_dep, jansson_dep])
simscan_dep = declare_dependency(link_with : simscan_lib, include_directories : top_inc,
  dependencies : [sim_dep, solver_dep, patterns_dep])

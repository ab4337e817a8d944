# sim/: synthetic material database (see sim/README.md).
sim_lib = static_library('btfsim',
  'material.c', 'render.c', 'db.c', 'camera.c', 'frame.c',
  'outside.c',
  include_directories : top_inc,
  dependencies : [core_dep, model_dep, jansson_dep, openblas_dep, m_dep, thread_dep])
sim_dep = declare_dependency(link_with : sim_lib, include_directories : top_inc,
  dependencies : [core_dep, model_dep, m_dep, thread_dep])

# solver/: basis learning, merge, projection, metrics
solver_lib = static_library('btfsolver', 'wlra.c', 'wlra-spd.c', 'wlra-ref.c', 'wlra-init.c', 'robust.c', 'merge.c', 'metrics.c', 'logbasis.c', 'logmux.c', 'logfile.c', 'logresult.c', 'logest.c', 'recon.c', 'online.c', 'serial.c', 'train.c', 'score.c',
  include_directories : top_inc,
  dependencies : [core_dep, openblas_dep, lapacke_dep, m_dep])
solver_dep = declare_dependency(link_with : solver_lib, include_directories : top_inc,
  dependencies : [core_dep, openblas_dep, lapacke_dep, m_dep])

# solver/: basis learning, merge, projection, metrics
#
# One static library with every solver source. metrics.c and logbasis.c are
# written by another engineer; fs.exists keeps the library building while
# they are not there yet (re-run `meson setup --reconfigure` once they land).
fs = import('fs')
solver_srcs = []
foreach f : ['wlra.c', 'merge.c', 'metrics.c', 'logbasis.c']
  if fs.exists(f)
    solver_srcs += f
  endif
endforeach
solver_lib = static_library('btfsolver', solver_srcs,
  include_directories : top_inc,
  dependencies : [core_dep, openblas_dep, lapacke_dep, m_dep])
solver_dep = declare_dependency(link_with : solver_lib, include_directories : top_inc,
  dependencies : [core_dep, openblas_dep, lapacke_dep, m_dep])

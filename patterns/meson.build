# patterns/: multiplexing codes, sample selection, schedules
patterns_lib = static_library('btfpatterns', 'codes.c', 'select.c', 'schedule.c',
  include_directories : top_inc,
  dependencies : [core_dep, solver_dep, openblas_dep, lapacke_dep, jansson_dep, m_dep])
patterns_dep = declare_dependency(link_with : patterns_lib, include_directories : top_inc,
  dependencies : [core_dep, solver_dep, openblas_dep, lapacke_dep, jansson_dep, m_dep])

# patterns/: multiplexing codes, sample selection, schedules and their
# exposure and timing plan (plan.c) and the fallback extension's (plan-fallback.c)
patterns_lib = static_library('btfpatterns', 'codes.c', 'select.c', 'schedule.c', 'plan.c',
  'plan-fallback.c', 'design.c',
  include_directories : top_inc,
  dependencies : [core_dep, model_dep, solver_dep, openblas_dep, lapacke_dep, jansson_dep, m_dep])
patterns_dep = declare_dependency(link_with : patterns_lib, include_directories : top_inc,
  dependencies : [core_dep, model_dep, solver_dep, openblas_dep, lapacke_dep, jansson_dep, m_dep])

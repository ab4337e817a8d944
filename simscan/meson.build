# simscan/: a simulated sample through a schedule and btfd's final fit, and
# the estimate's calibration (simscan.h). A module of its own, above sim/,
# solver/ and patterns/: it renders (sim), plans (patterns) and fits
# (solver), which none of them may do for the others.
simscan_lib = static_library('btfsimscan', 'simscan.c',
  include_directories : top_inc,
  dependencies : [sim_dep, solver_dep, patterns_dep, jansson_dep])
simscan_dep = declare_dependency(link_with : simscan_lib, include_directories : top_inc,
  dependencies : [sim_dep, solver_dep, patterns_dep])

# tools/: the `btf` command line.
btf_exe = executable('btf',
  'btf.c', 'db.c', 'cmd-synth.c', 'cmd-train.c', 'cmd-project.c', 'cmd-info.c',
  'cmd-realism.c', 'cmd-import.c',
  include_directories : top_inc,
  dependencies : [solver_dep, sim_dep, config_dep, core_dep, openblas_dep, jansson_dep],
  install : true)

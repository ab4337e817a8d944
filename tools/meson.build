# tools/: the `btf` command line.
# libcurl: `btf scan`, the daemon's REST client (cmd-scan.c).
curl_dep = dependency('libcurl')

# OpenMPI (the mpi feature): `mpirun -np N btf train` spreads the materials
# (tools/btf-mpi.c; without it btf refuses to run under mpirun)
btf_args = mpi_dep.found() ? ['-DBTF_HAVE_MPI'] : []

btf_exe = executable('btf',
  'btf.c', 'db.c', 'cmd-synth.c', 'cmd-train.c', 'cmd-project.c', 'cmd-info.c',
  'cmd-realism.c', 'cmd-import.c',
  'cmd-plan.c', 'cmd-simulate.c', 'cmd-reconstruct.c', 'cmd-render.c',
  'cmd-eval.c', 'eval-paradigms.c', 'eval-report.c', 'eval-unknown.c', 'eval-classes.c', 'plan-k.c', 'plot.c', 'cmd-scan.c', 'cmd-score.c',
  'btf-mpi.c',
  include_directories : top_inc, c_args : btf_args,
  dependencies : [curl_dep, cairo_dep, simscan_dep, solver_dep, sim_dep, config_dep, core_dep, openblas_dep,
                  jansson_dep, mpi_dep],
  install : true)

# btf-emu: the Modbus dome and turntable emulator (a dry-run and test peer;
# it reads rig files, so it lives with the tools, above config/)
subdir('emu')

# the man pages (help2man) and bash's completion of btf
subdir('man')
install_data('btf.bash-completion', rename : 'btf',
             install_dir : get_option('datadir') / 'bash-completion' / 'completions')

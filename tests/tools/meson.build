# tests for config/ and tools/
test('config', executable('test-config', 'test-config.c',
       include_directories : [top_inc, test_inc], dependencies : [config_dep]),
     args : [meson.project_source_root() / 'config' / 'rigs'], suite : 'unit')
test('cli', find_program('cli.sh'), args : [btf_exe, btfd_exe, meson.project_version()],
     suite : 'unit', timeout : 300)
test('expo', executable('test-expo', 'test-expo.c', '../../tools/plan-k.c',
       '../../tools/db.c',
       include_directories : [top_inc, test_inc],
       dependencies : [simscan_dep, solver_dep, sim_dep, patterns_dep, core_dep, config_dep]),
     suite : 'unit', timeout : 60)
test('plank', executable('test-plank', 'test-plank.c', '../../tools/plan-k.c',
       '../../tools/db.c',
       include_directories : [top_inc, test_inc],
       dependencies : [simscan_dep, solver_dep, sim_dep, patterns_dep, core_dep]),
     suite : 'unit', timeout : 30)
test('fallback-plan', executable('test-fallback-plan', 'test-fallback-plan.c',
       include_directories : [top_inc, test_inc],
       dependencies : [simscan_dep, solver_dep, sim_dep, patterns_dep, core_dep]),
     suite : 'unit', timeout : 60)
test('eval', executable('test-eval', 'test-eval.c',
       include_directories : [top_inc, test_inc], dependencies : [patterns_dep]),
     args : [btf_exe], suite : ['sim', 'slow'], timeout : 180)
test('plot', executable('test-plot', 'test-plot.c', '../../tools/plot.c',
       include_directories : [top_inc, test_inc], dependencies : [cairo_dep, core_dep, m_dep]),
     suite : 'unit', timeout : 30)
# measured-data flaws through the command line's reconstruction (issue 24)
btf_damage_exe = executable('btf-damage', 'btf-damage.c',
  include_directories : [top_inc, test_inc], dependencies : [core_dep])
test('dirty-recon', find_program('dirty-recon.sh'), args : [btf_exe, btf_damage_exe],
     suite : 'unit', timeout : 300)
utia_gen_exe = executable('utia-gen', 'utia-gen.c',
  include_directories : [top_inc, test_inc], dependencies : [core_dep, sim_dep])
test('import-dirty', find_program('import-dirty.sh'), args : [btf_exe, utia_gen_exe],
     suite : 'unit', timeout : 300)
# the expected error against the simulated one, both designs (issue 25)
test('design-predict', find_program('design.sh'), args : [btf_exe], suite : 'unit',
     timeout : 120)
# can the frames choose the class (issue 23): btf eval --classes, tiny
test('eval-classes', find_program('eval-classes.sh'), args : [btf_exe],
     suite : 'sim', timeout : 180)

# the man pages (when help2man built them; scripts/deps installs it) and the
# bash completion, against the programs' own --help
man_args = [btf_exe, meson.project_source_root() / 'tools' / 'btf.bash-completion', btfd_exe]
if is_variable('btf_man')
  man_args += [btf_man, btfd_man]
endif
test('man-completion', find_program('man-completion.sh'), args : man_args, suite : 'unit',
     timeout : 60)
# `btf train` under mpirun -np 2 and -np 3, `btf eval`'s folds over 2 ranks,
# on loopback (the mpi feature).
# Its own suite, so the sanitizer pass leaves it out: OpenMPI's start-up
# keeps allocations LeakSanitizer would report as ours.
if mpi_dep.found()
  test('mpi-train', find_program('mpi-train.sh'), args : [btf_exe], suite : 'mpi',
       timeout : 300)
  test('mpi-eval', find_program('mpi-eval.sh'), args : [btf_exe], suite : 'mpi',
       timeout : 400)
endif

# config/: rig descriptions (and, with the daemon, btfd.conf), read with inih.
rigs_dir = get_option('prefix') / get_option('datadir') / 'btfd' / 'rigs'
config_lib = static_library('btfconfig', 'rig-ini.c',
  include_directories : top_inc,
  c_args : ['-DBTF_RIGS_DIR="' + rigs_dir + '"'],
  dependencies : [core_dep, model_dep, inih_dep])
config_dep = declare_dependency(link_with : config_lib, include_directories : top_inc,
  dependencies : [core_dep, model_dep, inih_dep])
install_data('rigs/tiny.ini', 'rigs/small.ini', 'rigs/paper.ini', install_dir : rigs_dir)

# Man pages, from the programs' own --help by help2man (Debian's help2man;
# without it the build simply has no man pages): btf(1) with every
# command's options, btfd(8).
help2man = find_program('help2man', required : false)
if help2man.found()
  btf_h2m = custom_target('btf-commands.h2m', output : 'btf-commands.h2m',
    command : [find_program('commands.sh'), btf_exe, '@OUTPUT@'])
  btf_man = custom_target('btf.1', output : 'btf.1', input : btf_h2m,
    command : [help2man, '--no-info', '--section=1',
               '--name=sparse, multiplexed BTF capture: the command line',
               '--include=@INPUT@', '--output=@OUTPUT@', btf_exe],
    install : true, install_dir : get_option('mandir') / 'man1', build_by_default : true)
  btfd_man = custom_target('btfd.8', output : 'btfd.8',
    command : [help2man, '--no-info', '--section=8',
               '--name=the BTF capture daemon: REST API, scan queue, rig',
               '--output=@OUTPUT@', btfd_exe],
    install : true, install_dir : get_option('mandir') / 'man8', build_by_default : true)
endif

# systemd/: unit files, with the install paths substituted.
unit_conf = configuration_data()
unit_conf.set('BINDIR', get_option('prefix') / get_option('bindir'))
unit_conf.set('DOCDIR', get_option('prefix') / get_option('datadir') / 'doc' / 'btfd')
unitdir = get_option('prefix') / 'lib' / 'systemd' / 'system'
systemd_units = []
foreach u : ['btfd.service', 'btfd-batch.service']
  systemd_units += configure_file(input : u + '.in', output : u,
                                  configuration : unit_conf,
                                  install_dir : unitdir)
endforeach
install_data('btfd-batch.timer', install_dir : unitdir)
systemd_timer = files('btfd-batch.timer')

# systemd-analyze verify on the built unit files (skipped without systemd-analyze).
test('systemd-verify', find_program('verify.sh'),
     args : [meson.project_build_root() / 'systemd', systemd_timer, btfd_exe, btf_exe],
     suite : 'unit')

# tests for the "usb" stage backend (drivers/rig-usb.c). Each scenario runs
# under umockdev-run with stage.umockdev (the device: sysfs, udev,
# descriptors) and its own ioctl script of bulk URBs (SCENARIO.ioctl,
# written by hand from the protocol table in rig-usb.c: an OUT URB, then
# indented under it the IN URB that answers it). 'keys' needs no device.
# Without umockdev-run the device scenarios skip (exit 77) with the reason.
# Under umockdev-run they are in the suite 'preload', which the sanitizer
# setup leaves out (tests/meson.build says why).
if usb_dep.found()
  test_usb = executable('test-usb', 'test-usb.c',
    include_directories : test_inc, dependencies : [drivers_dep, usb_dep])
  test('drivers-usb-keys', test_usb, args : ['keys'], suite : ['unit', 'drivers'], timeout : 60)
  umockdev_run = find_program('umockdev-run', required : false)
  foreach sc : ['basic', 'badreply', 'timeout', 'open', 'wrap', 'compose', 'late']
    # late: wrap's script, through a transport that holds one reply back
    script = (sc == 'late' ? 'wrap' : sc) + '.ioctl'
    if umockdev_run.found()
      test('drivers-usb-' + sc, umockdev_run,
           args : ['-d', files('stage.umockdev'),
                   '-i', '/dev/bus/usb/001/005=' + (meson.current_source_dir() / script),
                   '--', test_usb, sc],
           suite : ['unit', 'drivers', 'preload'], timeout : 60)
    else
      test('drivers-usb-' + sc, test_usb, args : [sc, 'no-umockdev'],
           suite : ['unit', 'drivers'], timeout : 60)
    endif
  endforeach
endif

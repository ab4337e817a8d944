# The Modbus backends against btf-emu over real libmodbus (TCP on loopback,
# RTU through a socat pty pair). Each group is its own process; the RTU
# groups skip (77) without socat.
if modbus_dep.found() and is_variable('btf_emu_exe')
  socat_prog = find_program('socat', required : false)
  socat_path = socat_prog.found() ? socat_prog.full_path() : ''
  test_modbus = executable('test-modbus', 'test-modbus.c',
    include_directories : test_inc, dependencies : [drivers_dep, modbus_dep, thread_dep])
  foreach g : [['keys', ['unit', 'drivers']], ['tcp', ['unit', 'drivers']],
               ['rtu', ['unit', 'drivers']], ['fault', ['drivers', 'fault']],
               ['fault-rtu', ['drivers', 'fault']], ['busy', ['drivers', 'fault']],
               ['axis', ['unit', 'drivers']], ['watchdog', ['drivers', 'fault']]]
    test('drivers-modbus-' + g[0], test_modbus,
      args : [g[0], btf_emu_exe.full_path(), socat_path],
      depends : btf_emu_exe, suite : g[1], timeout : 60, is_parallel : false)
  endforeach
endif

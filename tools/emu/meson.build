# btf-emu: a Modbus TCP/RTU server playing the LED dome and the turntable
# (DESIGN §4), with the rig spec's timing and selectable faults; the peer of
# drivers/rig-modbus.c in tests and benchmarks. Built only with libmodbus.
if modbus_dep.found()
  btf_emu_exe = executable('btf-emu', 'btf-emu.c',
    include_directories : top_inc,
    dependencies : [modbus_dep, sim_dep, config_dep, m_dep],
    install : true)
endif

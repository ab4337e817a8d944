# drivers/: the rig interface (rig.h), its composer and backends. The
# simulator and the fault shim need nothing beyond core, model and sim;
# each hardware backend joins behind its meson feature and defines
# BTF_HAVE_<LIB> for rig.c's tables.
drivers_src = ['rig.c', 'rig-sim.c', 'rig-fault.c']
drivers_args = []
drivers_deps = [core_dep, model_dep, sim_dep, m_dep, thread_dep]
if modbus_dep.found()
  drivers_src += ['rig-modbus.c']
  drivers_args += ['-DBTF_HAVE_MODBUS']
  drivers_deps += [modbus_dep]
endif
if aravis_dep.found()
  drivers_src += ['rig-aravis.c', 'rectify.c']
  drivers_args += ['-DBTF_HAVE_ARAVIS']
  drivers_deps += [aravis_dep]
endif
if gpiod_dep.found()
  drivers_src += ['rig-gpio.c', 'gpio-line.c']
  drivers_args += ['-DBTF_HAVE_GPIOD']
  drivers_deps += [gpiod_dep]
endif
if usb_dep.found()
  drivers_src += ['rig-usb.c']
  drivers_args += ['-DBTF_HAVE_USB']
  drivers_deps += [usb_dep]
endif
drivers_lib = static_library('btfdrivers', drivers_src,
  include_directories : top_inc, c_args : drivers_args,
  dependencies : drivers_deps)
drivers_dep = declare_dependency(link_with : drivers_lib, include_directories : top_inc,
  compile_args : drivers_args, dependencies : drivers_deps)

project('btfd', 'c',
  version : '0.1.0',
  license : 'MIT',
  meson_version : '>= 1.0.0',
  default_options : ['c_std=gnu11', 'warning_level=2', 'buildtype=release',
                     'b_ndebug=false'])

cc = meson.get_compiler('c')
add_project_arguments('-D_GNU_SOURCE', '-Wno-unused-parameter',
  # a call to an undeclared function links and then runs with a guessed
  # signature: never let it build
  '-Werror=implicit-function-declaration', language : 'c')

m_dep = cc.find_library('m')
thread_dep = dependency('threads')
openblas_dep = dependency('openblas')
lapacke_dep = dependency('lapacke')
# The C core of OpenEXR only; the C++ half is never linked.
openexr_pc = dependency('OpenEXR', version : '>= 3.1')
openexr_dep = declare_dependency(
  dependencies : [openexr_pc.partial_dependency(compile_args : true, includes : true),
                  cc.find_library('OpenEXRCore-3_1')])
jansson_dep = dependency('jansson')
inih_dep = dependency('inih')
png_dep = dependency('libpng')
# cairo: text and lines in pictures people read: the eval's plots and image
# grids (tools/plot.c) and a scan's labelled preview (daemon/preview.c)
cairo_dep = dependency('cairo')

# Hardware backends: each optional, the simulator build needs none.
modbus_dep = dependency('libmodbus', required : get_option('modbus'))
gpiod_dep = dependency('libgpiod', required : get_option('gpiod'))
aravis_dep = dependency('aravis-0.8', required : get_option('aravis'))
usb_dep = dependency('libusb-1.0', required : get_option('usb'))
mpi_dep = dependency('ompi-c', required : get_option('mpi'))

top_inc = include_directories('.')
# the one version string: btf --version, btfd --version, /health, /metrics;
# and where btfd finds its installed operator console (daemon/console/)
configure_file(output : 'btf-version.h',
               configuration : {'BTF_VERSION' : '"' + meson.project_version() + '"',
                                'BTFD_CONSOLE_DIR' : '"' + (get_option('prefix') /
                                  get_option('datadir') / 'btfd' / 'console') + '"'})

subdir('core')
subdir('model')
subdir('config')
subdir('solver')
subdir('patterns')
subdir('sim')
subdir('simscan')
subdir('drivers')
subdir('daemon')
subdir('tools')
subdir('systemd')
subdir('tests')
subdir('bench')

core_lib = static_library('btfcore',
  'error.c', 'log.c', 'progress.c', 'rig.c', 'data.c', 'select.c',
  'exrio.c', 'store.c', 'factor.c', 'import-utia.c', 'hdr.c',
  'frames.c', 'image.c', 'inspect.c', 'parse.c',
  include_directories : top_inc,
  dependencies : [openexr_dep, jansson_dep, png_dep, m_dep, thread_dep])
core_dep = declare_dependency(link_with : core_lib, include_directories : top_inc,
  dependencies : [openexr_dep, jansson_dep, png_dep, m_dep, thread_dep])

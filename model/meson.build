# model/: the rig's physical model without randomness (model.h): the camera's
# response and brackets, auto exposure, the timing of a schedule.
model_lib = static_library('btfmodel', 'camera.c', 'exposure.c', 'timing.c',
  include_directories : top_inc,
  dependencies : [core_dep, openblas_dep, m_dep])
model_dep = declare_dependency(link_with : model_lib, include_directories : top_inc,
  dependencies : [core_dep, m_dep])

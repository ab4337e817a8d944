# tests for model/: the timing of a schedule against hand arithmetic and its
# calibration against the recorded rig times
test('timing', executable('test-timing', 'test-timing.c',
       include_directories : test_inc, dependencies : [model_dep, core_dep]),
     suite : ['unit', 'properties'], timeout : 60)

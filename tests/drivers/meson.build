# tests for drivers/: the composer, the sim backends and the fault shim
foreach t : ['rig', 'rig-fault']
  test('drivers-' + t, executable('test-' + t, 'test-' + t + '.c',
         include_directories : test_inc, dependencies : [drivers_dep]),
       suite : ['unit', 'drivers'], timeout : 60)
endforeach

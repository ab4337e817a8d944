# tests for sim/
test_sim = executable('test-sim', 'test-sim.c',
  include_directories : test_inc,
  dependencies : [sim_dep, core_dep, jansson_dep])
test('sim-unit', test_sim, suite : ['unit', 'sim'], timeout : 120)

# The database test renders 12 leathers (and every class) at `small`, checks
# the per-sample dynamic range and prints timings and brightness. It writes
# through btf_store_* too.
test_sim_db = executable('test-sim-db', 'test-sim-db.c',
  include_directories : test_inc,
  c_args : ['-DBTF_SIM_TEST_STORE=1'],
  dependencies : [sim_dep, core_dep])
# 'slow': scripts/test --quick leaves these out (CI runs them)
test('sim-db-small', test_sim_db, suite : ['sim', 'slow'], timeout : 600)

# rig physics: camera noise, HDR merge (timing: tests/model)
test('camera', executable('test-camera', 'test-camera.c',
       include_directories : test_inc, dependencies : [sim_dep, core_dep]),
     suite : ['unit', 'properties'], timeout : 60)
test('hdr', executable('test-hdr', 'test-hdr.c',
       include_directories : test_inc, dependencies : [sim_dep, core_dep]),
     suite : ['unit', 'properties'], timeout : 60)
test('frame', executable('test-frame', 'test-frame.c',
       include_directories : test_inc, dependencies : [sim_dep, core_dep]),
     suite : ['unit'], timeout : 60)
test('frame-views', executable('test-frame-views', 'test-frame-views.c',
       include_directories : test_inc, dependencies : [sim_dep, core_dep]),
     suite : ['unit'], timeout : 60)

# The weaves' fibre lobe: Fresnel, mirror-cylinder energy, directional
# albedo <= 1 by quadrature, reciprocity.
test('fibre', executable('test-fibre', 'test-fibre.c',
       include_directories : test_inc, dependencies : [sim_dep, core_dep]),
     suite : ['unit', 'sim', 'properties'], timeout : 60)

# The outside generator (sim/outside.c): determinism, the floor, hand-made
# hard shadows, Beckmann / Cook-Torrance energy and reciprocity, and the
# classes' floor fraction and brightness against a leather of the database.
test('outside', executable('test-outside', 'test-outside.c',
       include_directories : test_inc, dependencies : [sim_dep, core_dep]),
     suite : ['unit', 'sim', 'properties'], timeout : 120)

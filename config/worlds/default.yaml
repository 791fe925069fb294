# The MuJoCo granular cell: three factories' grippers x two materials (docs/WORLD.md).
# Lengths mm, times s, forces N, densities kg/m^3. Every key is documented in
# trendid_ros/core/world/config.py; a key left out takes its default there.
name: default

solver:            # pinned: held mass depends on the solver and the motion profile
  timestep_s: 0.006
  iterations: 10
  solver: PGS
  jacobian: sparse
  integrator: implicitfast
  cone: elliptic
  contact_solref: [0.012, 1.0]
  contact_solimp: [0.95, 0.99, 0.001]
  rotational_armature: 2.0

patch:             # the local patch of the tray under the gripper
  size_mm: [42.0, 42.0]
  wall_mm: 300.0
  layer_mm: 42.0   # piece count = layer x area x pour_packing / mean piece volume
  pour_s: 2.4
  settle_s: 0.24
  eject_margin_mm: 5.0

camera:            # pinhole above the patch centre; the 64 px image spans the patch
  height_mm: 400.0
  image_px: 64
  mm_per_px: 0.65625
  depth_noise_mm: 0.5
  depth_quantum_mm: 1.0
  invalid_fraction: 0.004
  invalid_slope: 3.0
  invalid_slope_prob: 0.1
  surface_patch_mm: 6.0

scale:
  noise_g: 0.02
  quantum_g: 0.01

session:
  seed: 0
  sessions_per_material: 10
  grasps_per_session: 45
  start_date: '2026-03-02'
  max_days_between: 3
  depth_min_mm: 10.0
  depth_max_mm: 38.0
  target_weight_g: 6.0
  tolerance_g: 0.75
  cycle_s: 15.0
  gap_mean_s: 15.0
  pause_prob: 0.05
  pause_s: [120.0, 600.0]

drift:
  start_jitter: 0.02
  rate_jitter: 0.3
  wiggle_tau_s: 600.0
  wiggle_rel: 0.8
  wiggle_floor_per_h: 0.01
  moisture_range: [0.0, 0.4]

materials:
  green_onion:     # chopped rings: short capsules
    shape: capsule
    radius_mm: [1.8, 2.4]
    length_mm: [4.0, 8.0]
    density_kg_m3: 950.0
    friction: 0.6
    packing: 0.6
    pour_packing: 0.76   # what the pour reaches (world-check: bulk 1.27x the stated)
    repose_deg: 40.0
    friction_per_moisture: 1.5
    density_per_moisture: 1.0
    conditions:
      - {moisture: 0.22, rate_per_h: -0.10}
      - {moisture: 0.06, rate_per_h: 0.04, size_scale: 1.1}
      - {moisture: 0.14, rate_per_h: 0.08, size_scale: 0.9}
      - {moisture: 0.30, rate_per_h: -0.05}
  chili:           # thick round slices: short fat capsules
    shape: capsule
    radius_mm: [2.4, 3.0]
    length_mm: [2.0, 5.0]
    density_kg_m3: 1050.0
    friction: 0.5
    packing: 0.6
    pour_packing: 0.70   # what the pour reaches (world-check: bulk 1.17x the stated)
    repose_deg: 35.0
    friction_per_moisture: 1.2
    density_per_moisture: 1.0
    conditions:
      - {moisture: 0.20, rate_per_h: -0.08}
      - {moisture: 0.05, rate_per_h: 0.05}
      - {moisture: 0.12, rate_per_h: 0.06, size_scale: 0.9}
      - {moisture: 0.28, rate_per_h: -0.04, size_scale: 1.1}

grippers:          # closing along x; footprint = gap_mm x width_mm
  f1: {gap_mm: 20.0, width_mm: 24.0, stroke_mm: 7.0, close_force_n: 4.0, close_s: 0.15}
  f2: {gap_mm: 22.0, width_mm: 26.0, stroke_mm: 7.0, close_force_n: 2.5, close_s: 0.10,
       descend_mm_s: 200.0}
  f3: {gap_mm: 20.0, width_mm: 26.0, stroke_mm: 7.0, close_force_n: 6.0, close_s: 0.20,
       lift_mm_s: 150.0}

# A tiny world for the tests and smoke runs: a 30 mm patch of ~60 pieces, one factory, one
# material, 16 px images (docs/WORLD.md). Not a cell to measure anything on.
name: tiny
patch: {size_mm: [30.0, 30.0], layer_mm: 14.0, pour_s: 1.2, settle_s: 0.12}
camera: {image_px: 16, mm_per_px: 1.875, surface_patch_mm: 6.0}
session:
  sessions_per_material: 1
  grasps_per_session: 3
  depth_min_mm: 3.0
  depth_max_mm: 10.0
materials:
  green_onion:
    shape: capsule
    radius_mm: [1.8, 2.4]
    length_mm: [4.0, 8.0]
    conditions:
      - {moisture: 0.1, rate_per_h: 0.05}
grippers:
  f1: {gap_mm: 12.0, width_mm: 14.0, stroke_mm: 4.0, finger_height_mm: 24.0}

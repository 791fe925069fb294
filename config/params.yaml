# Parameters of the cell: grasp_weight_node (node name grasp_weight_predictor) and sim_cell.
# Use with `--ros-args --params-file config/params.yaml` or launch/cell.launch.py; the keys
# match the node names in any namespace (`/**/`), so a namespaced cell uses the same file.
# Descriptions and ranges: `ros2 param describe /grasp_weight_predictor <name>`.
/**/grasp_weight_predictor:
  ros__parameters:
    # model_path: set it on the command line or the launch file's model_path argument.
    # depth_min_mm / depth_max_mm: default to the model's trained depth range.
    target_weight_g: 6.0         # the simulated cell's recommended target
    tolerance_g: 0.75
    num_candidates: 64
    policy: max_in_tolerance       # or explore (random depths, for collecting data), or
                                   # average_quantity (packs to the e-mark's rules)
    quantity_tail_bound: 0.005     # average_quantity: P(pack < Qn - T1) bound per pack
    tolerable_negative_error_g: 0.0  # T1; 0: Annex I of Directive 76/211/EEC by Qn
    pack_max_topups: 0             # top-up grasps per pack (0: one grasp a pack)
    pack_topup_t1_fraction: 1.0    # top up a pack below Qn - f x T1
    pack_topup_probability: 0.2    # the largest P(top-up) of a first grasp (packs of ~1.2)
    pack_mean_buffer_t1: 1.0       # the lot's packs kept this many T1 above n x Qn
    pack_timeout_s: 30.0           # a top-up not come by then: the pack is done as it is
    state_dir: ''                  # a directory: the journal survives restarts
    scale_msg_type: float64        # or wrench (geometry_msgs/WrenchStamped, force.z in N)
    # The scale: per_grasp (a weight per grasp) or stream (a load cell's continuous reading;
    # each grasp's weight is the settled step: docs/INTERFACE.md, The scale).
    scale_mode: per_grasp
    scale_settle_tolerance_g: 0.5
    scale_settle_s: 0.3
    scale_min_step_g: 1.0
    image_reliability: best_effort # or reliable
    max_weight_g: 1000.0
    min_valid_fraction: 0.05
    # Region of interest of the camera frame, pixels (0 sizes: to the frame's edge, so the
    # default is the whole image); topic depth/roi (sensor_msgs/RegionOfInterest) overrides it.
    roi_x: 0
    roi_y: 0
    roi_width: 0
    roi_height: 0
    roi_mm_per_px: 0.0             # camera mm per pixel at the tray (the calibration's scale;
                                   # depth/camera_info wins); 0: not stated, region not checked
    roi_scale_tolerance: 0.2       # region size in mm vs the model's trained region
    # Cell calibration (docs/INTERFACE.md, Cell calibration): what the footprint volumes of a
    # model with inputs both/volume are computed with. 0 / '': the model's training calibration
    # (when its training cells share the value); a model trained on several grippers needs the
    # footprint. launch/cell.launch.py sim:=true passes the simulated factory's.
    calibration_floor_mm: 0.0            # camera to the empty tray's floor, mm
    calibration_footprint_length_mm: 0.0 # gripper footprint, mm (length and width together)
    calibration_footprint_width_mm: 0.0
    calibration_footprint_angle_deg: 0.0 # its length from the image x axis, deg (ccw on screen)
    calibration_surface_patch_mm: 0.0    # centre patch the insertion depth is measured from, mm
    calibration_surface_ref: ''          # mean or median of that patch
    seed: 0
    # Lots (docs/INTERFACE.md, Lots): detection of unannounced material lot changes, its
    # sensitivity (the CUSUM threshold, nats: lower = earlier detection, more false alarms),
    # and the library of past lots (state_dir/lots.json) new lots start from.
    lot_detection: true
    lot_change_threshold: 8.0
    lot_library: true
    fleet_topic: /fleet/lots       # the plant's shared closed lots ('' : not shared)
    fleet_min_grasps: 10           # shorter lots are not shared
    diagnostics_period_s: 1.0
    autostart: true                # false: a managed node, driven by ~/change_state

/**/sim_cell:
  ros__parameters:
    factory: f1                    # launch/cell.launch.py: its factory argument
    material: green_onion
    seed: 1000
    condition: -1
    date: ''
    start_s: 0.0
    grasps: 45
    period_s: 0.0
    decision_timeout_s: 2.0
    image_encoding: 16UC1
    image_px: 64
    scale_msg_type: float64
    publish_executed_depth: true
    calibrate_node: true           # set the node's calibration to the factory's first
    min_subscribers: 1
    # The scale: per_grasp (a weight per grasp) or stream (a simulated load cell streaming its
    # reading; each grasp lands scale_place_s after it and rings down, the next image comes
    # scale_cycle_s after the landing at the earliest; scale_empty_every N empties the bin).
    scale_mode: per_grasp
    scale_rate_hz: 100.0
    scale_noise_g: 0.03
    scale_place_s: 0.3
    scale_cycle_s: 1.5
    scale_empty_every: 0

# One cell's parameters for grasp_weight_node (node name grasp_weight_predictor): copy it,
# put your cell's calibration in it, and start the node with it:
#   ros2 run trendid_ros grasp_weight_node --ros-args --params-file cell.yaml -p model_path:=...
#   ros2 launch trendid_ros cell.launch.py model_path:=... params_file:=cell.yaml
# The values below are a real calibration: the simulated factory f1's
# (SimConfig().calibration('f1'), written by nodes/cell_calibration.as_params; a test holds
# them equal), so the shipped models/default.pt starts with this file as it is. Every other
# parameter keeps its declared default (config/params.yaml lists them all; docs/INTERFACE.md,
# Parameters). The key matches the node in any namespace (/cell1/grasp_weight_predictor too).
/**/grasp_weight_predictor:
  ros__parameters:
    target_weight_g: 6.0
    tolerance_g: 0.75
    # Region of interest of the camera frame, pixels (0 sizes: to the frame's edge).
    roi_x: 0
    roi_y: 0
    roi_width: 0
    roi_height: 0
    # The cell calibration (docs/INTERFACE.md, Cell calibration).
    # Camera scale at the tray, mm per pixel: floor distance / focal length in pixels. A
    # depth/camera_info topic wins over it (mm_per_px = calibration_floor_mm / (K[0] / binning_x)).
    roi_mm_per_px: 1.0
    # Camera to the empty tray's floor, mm: `trendid calibrate-floor EMPTY_TRAY_BAG`.
    calibration_floor_mm: 400.0
    # The gripper's footprint: the rectangle its open jaws enclose, mm, and the angle of its
    # length from the image x axis (degrees, counter-clockwise on screen).
    calibration_footprint_length_mm: 36.0
    calibration_footprint_width_mm: 24.0
    calibration_footprint_angle_deg: 0.0
    # The centre patch the robot measures its insertion depth from, mm, and how it reads it.
    calibration_surface_patch_mm: 6.0
    calibration_surface_ref: mean

# The Trend state Z = [z; z_dot] of the current environment (material lot) with its
# covariance: published on activation and after each update or reset. z is a dimensionless
# latent of d values; z_dot is its rate of change per grasp.

# stamp: when the state was estimated (the stamp of the last weighed grasp's image, or the
# node's clock on activation and reset); frame_id: empty.
std_msgs/Header header

# Trend ID z, d values (dimensionless).
float64[] z
# Its velocity z_dot, d values (per grasp).
float64[] z_dot
# Covariance of Z = [z; z_dot], a 2d x 2d matrix, row-major (4 d^2 values); empty where the
# estimator gives no covariance.
float64[] covariance

# Weighed grasps in the estimation window.
uint32 grasps_in_window
# Weighed grasps since the last lot change.
uint32 grasps_in_lot

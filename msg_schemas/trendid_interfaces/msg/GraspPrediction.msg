# The prediction for one depth image: the grasp-weight distribution at every candidate
# insertion depth and the depth chosen. SI units throughout: metres, kilograms.

# The depth image's header: its stamp and frame_id, unchanged.
std_msgs/Header header

# Candidate insertion depths, m, ascending.
float64[] depths_m
# Predicted mean grasp weight mu(a) at each candidate depth, kg.
float64[] mean_kg
# Predicted standard deviation sigma(a) at each candidate depth, kg.
float64[] std_kg
# P(|weight - target_kg| <= tolerance_kg) under N(mu(a), sigma(a)^2) at each depth, 0..1.
float64[] p_in_tolerance

# Target grasp weight, kg.
float64 target_kg
# Half-width of the tolerance band around target_kg, kg.
float64 tolerance_kg
# The depth sent to the robot, m: depths_m[chosen_index].
float64 chosen_depth_m
# Index of the chosen depth in depths_m.
uint32 chosen_index

# A change of material lot (a new environment): the Trend state was forgotten and starts
# again from its prior.

string REASON_DETECTED=detected
string REASON_ANNOUNCED=announced

# stamp: when the change took effect; frame_id: empty.
std_msgs/Header header

# Why: REASON_DETECTED (the weights stopped fitting the Trend state) or REASON_ANNOUNCED
# (a reset was requested, e.g. ~/reset_trend).
string reason
# The detector's score when it fired (a log-likelihood ratio, dimensionless); 0 when announced.
float64 score
# Weighed grasps in the lot that ended.
uint32 grasps_in_lot

# A change of material lot (a new environment): the lot that ended joins the lot library and
# the Trend state starts again from the prior of a new lot.

string REASON_DETECTED=detected
string REASON_ANNOUNCED=announced

# stamp: when the change took effect: for REASON_DETECTED the image stamp of the weighed grasp
# that fired the detector, for REASON_ANNOUNCED the node's clock when the reset was asked;
# frame_id: empty.
std_msgs/Header header

# Why: REASON_DETECTED (the weights stopped fitting the Trend state) or REASON_ANNOUNCED
# (a reset was requested, e.g. ~/reset_trend).
string reason
# The detector's score when it fired (dimensionless, compared with the node's
# lot_change_threshold); 0 when announced.
float64 score
# Weighed grasps in the lot that ended.
uint32 grasps_in_lot
# Newest weighed grasps before the change attributed to the new lot (the detector's onset
# estimate; 0 when announced): the new lot's Trend state is fitted on them.
uint32 onset
# lot_id of the lot that ended, as recorded in the lot library; empty if it had no grasps
# (or the library is off).
string ended_lot
# Where the new lot's Trend state started at the change: the lot_id of the library lot whose
# state it started from, or "population" (the model's population prior). The node chooses it
# again after each of the lot's first few grasps (/diagnostics key lot_component: the current).
string component
# Lot changes (detected and announced) in the node's journal so far, this one included
# (since start without a state_dir).
uint32 lot_changes

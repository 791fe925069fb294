# A pack of the average-quantity system (grasp_weight_node, topic grasp/pack): one grasp or
# more (the first, then top-ups) that the cell puts into one pack. SI units (kg).

string EVENT_GRASP=grasp
string EVENT_DONE=done
string REASON_FILLED=filled
string REASON_MAX_TOPUPS=max_topups
string REASON_TIMEOUT=timeout
string REASON_LOT_CHANGE=lot_change

# EVENT_GRASP: the decided image's header (sent right after its grasp/prediction);
# EVENT_DONE: stamp of the pack's last grasp image, frame_id empty.
std_msgs/Header header
# EVENT_GRASP (the grasp of this decision goes into pack_id) or EVENT_DONE (the pack is done:
# the next decision starts a new pack).
string event
# The pack's id: increasing over the node's journal (1: the first); every grasp of one id goes
# into one pack.
uint64 pack_id
# EVENT_GRASP: this grasp's number in the pack (1: the first, 2 and on: a top-up);
# EVENT_DONE: the grasps in the pack.
uint32 grasp
# Top-ups allowed per pack (the node's pack_max_topups).
uint32 max_topups
# EVENT_GRASP: what the pack holds before this grasp; EVENT_DONE: the pack's weight, kg.
float64 weight
# EVENT_GRASP: what this grasp aims to add (Qn less what the pack holds), kg; EVENT_DONE: 0.
float64 aim
# EVENT_DONE: why (REASON_FILLED: at or above the top-up threshold; REASON_MAX_TOPUPS: below
# it with every top-up spent; REASON_TIMEOUT: its top-up did not come within pack_timeout_s;
# REASON_LOT_CHANGE: a lot change closed it). EVENT_GRASP: empty.
string reason
# The nominal quantity Qn (target_weight_g) and the tolerable negative error T1 in force, kg.
float64 nominal
float64 tolerable_negative_error

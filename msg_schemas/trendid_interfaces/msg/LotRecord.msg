# A closed material lot, as a cell shares it with the fleet (topic /fleet/lots): the Trend
# state Z = [z; z_dot] the lot started and ended in, and its facts. Every cell whose model has
# the same fingerprint adds it to its lot library, so a lot seen by one cell helps every
# cell's cold start when that lot (material) comes back.

# The layout of this message; a receiver refuses any other version.
uint32 FORMAT_VERSION=2

# stamp: when the record was published (the sender's clock); frame_id: empty.
std_msgs/Header header
# FORMAT_VERSION of the sender.
uint32 format_version

# Unique across cells, e.g. "cell1:1767000123.456789" (the cell and its first grasp's stamp).
string lot_id
# Material name; empty when unknown.
string material
# The supplier's lot or batch code (LotStart.batch of the lot); empty when unknown. A cell
# told the same batch starts from this record before its first grasp.
string batch
# The cell that closed the lot (its node namespace, without the leading slash).
string cell
# Hex digest of the model's weights and configuration: a receiver with another model ignores
# the record (its Trend states mean nothing there).
string model_fingerprint

# Stamp of the lot's first weighed grasp (its image's), s.
float64 t_start_s
# Stamp of the lot's last weighed grasp, s.
float64 t_end_s
# Weighed grasps in the lot (>= 1).
uint32 grasps

# Smoothed Z at the lot's first grasp, 2d values (dimensionless; z_dot per grasp).
float64[] start_state
# Z at the lot's last grasp, 2d values.
float64[] final_state
# Covariance of final_state, a 2d x 2d matrix, row-major (4 d^2 values).
float64[] final_covariance

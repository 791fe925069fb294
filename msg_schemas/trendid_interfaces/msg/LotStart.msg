# An announced lot change with the new lot's facts (topic lot/start, in): the plant (its MES,
# PLC or an operator) says which material lot the cell starts now. The node closes the
# current lot into its library (and shares it on the fleet topic) and starts the new one,
# from a library lot of the same batch if it holds one (a lot another cell already closed),
# else as ~/reset_trend does.

# stamp: when the lot starts (zero: the node's clock on receipt); frame_id: empty.
std_msgs/Header header
# Material name, e.g. "green_onion"; empty: unknown.
string material
# The supplier's lot or batch code of the material (on the crate, from the MES), e.g.
# "GO-2026-12-16-A"; empty: unknown (the lot then starts as after ~/reset_trend).
string batch

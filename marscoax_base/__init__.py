"""marscoax base: the contracts and conventions sitl, autopilot and gcs_tools share.

stdlib + numpy + pymavlink only (design §4): geo, frames and angles, numeric clamps, the
wire contract (ports, ids, lockstep bit, datagram framing, Zenoh batches, the controller
record) and the airframe model (Table H1)."""

"""MAVLink codecs of the autopilot: the HIL decoder and message signing."""

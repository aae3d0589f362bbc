"""marscoax autopilot: FESO + differential-flatness controller, navigator and MAVLink services."""

__version__ = "0.1.0"

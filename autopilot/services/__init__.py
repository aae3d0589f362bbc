"""Ground-facing vehicle services as pure state machines: commands, missions, parameters, telemetry, supervisor."""

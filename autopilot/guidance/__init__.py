"""Guidance, pure: mission items and validation, trajectory segments, references, the navigator."""

"""The autopilot's I/O shell: UDP links, the Zenoh bridge and its configuration, log pacing."""

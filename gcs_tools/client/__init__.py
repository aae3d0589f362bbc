"""Ground client library: the connection factory, the mission protocol client, mission files."""

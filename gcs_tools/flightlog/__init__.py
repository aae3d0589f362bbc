"""Flight logs: the MCAP writer, the fleet logger, log tools and plots."""

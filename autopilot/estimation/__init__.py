"""The controller's state source (truth today, an estimator later)."""

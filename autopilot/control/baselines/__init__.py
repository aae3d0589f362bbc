"""The paper's comparison baselines (never flown by the autopilot): high-order PID on the flat chain."""

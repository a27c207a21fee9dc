"""The built-in multi-UAV simulator: vehicles, targets, obstacles, scenarios and the engine."""

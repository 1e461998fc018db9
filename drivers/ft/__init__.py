"""Real wrist force/torque sensor drivers."""

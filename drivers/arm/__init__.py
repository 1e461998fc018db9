"""Arm models: kinematics of the manipulators a driver can command (see `drivers.arm.puma560`)."""

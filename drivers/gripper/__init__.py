"""Gripper drivers: pneumatic two-finger grippers driven through a 5/2 valve on a digital I/O module.

`drivers.gripper.valve` holds what every valve gripper shares (the options for the valve and its reed switches,
the command → output logic, and the classification of the switches into open / closed on a part / closed
empty / moving / fault); `cia401_valve` and `modbus_valve` only move bits over their bus.
"""

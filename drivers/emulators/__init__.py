"""Device emulators: each real device played over its own wire format (a pty, a CAN bus), for tests and dry runs.

An emulator runs in a thread of the test or of ``ftgrasp emulate``; what it reports comes from a wrench
source (`drivers.emulators.sources`): a replayed signal, or a spring contact that follows a moving probe.
Fault injection is part of each emulator's API, so a test can make the device misbehave on purpose.
`drivers.emulators.factories` maps each registered real-device driver to a factory that starts its emulator on a
private link and yields the driver's options; the contract tests take their devices from it.
"""

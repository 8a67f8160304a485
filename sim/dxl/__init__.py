"""A Dynamixel Protocol 2.0 device (X series) emulated on a pseudo-terminal.

`sim.dxl.packet` encodes and decodes packets, `sim.dxl.control_table` holds the X-series control
table, `sim.dxl.device` executes instructions against a simulated servo, and
`sim.dxl.pty_server.start_device` serves one on a pty that the unmodified `dynamixel_sdk` opens
like /dev/ttyUSB0. `sim.dxl.audit` compares what a client accepted with what the device sent (was a
stale reply taken as data?).
"""

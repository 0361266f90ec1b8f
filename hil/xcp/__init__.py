"""XCP on CAN (ASAM MCD-1 XCP 1.x): measurement and calibration of the running controller
with a calibration tool (CANape, INCA, pyxcp) against a generated A2L (docs/calibration.md)."""

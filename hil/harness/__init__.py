"""Harnesses that run the service against the emulator and judge the result: the demo
(two processes on a bus), the in-process co-simulation, replay of a CAN log, the fault matrix and
the soak.
"""

"""Real-time primitives shared by the controller service, the emulator and the bench: clocks
(wall, monotonic, virtual), the real-time set-up (scheduling, memory locking, CPU affinity), the
phase lock to the sensor frames and the latency histograms. Never imports Zenoh, matplotlib,
rich or json5 (tests/test_layers.py).
"""

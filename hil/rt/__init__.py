"""Real time: the 200 Hz controller service (its pure state machine, input store, settings,
clocks, real-time setup), the plant emulator's bus loop, and the demo that runs both.

``service``, ``state``, ``inputs``, ``clock``, ``config`` and ``realtime`` never import Zenoh,
matplotlib, rich or json5 (tests/test_layers.py): the controller process stays lean.
"""

"""The 200 Hz controller service: CAN inputs -> one controller step -> VALVE_CMD, with the
fault policy (docs/spec/architecture.md). Its pure state machine, the input store, the service
configuration, the delay monitor and the per-tick log. A gateway's controller process needs
only this, ``hil.rt`` and ``hil.can``: never Zenoh, matplotlib, rich or json5
(tests/test_layers.py).
"""

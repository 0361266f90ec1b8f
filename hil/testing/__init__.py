"""HIL tests that users write: the pytest plugin ``swing_hil`` (hil/testing/plugin.py, off
unless asked for: hil/testing/entry.py), its :class:`~hil.testing.rig.Rig`, the assertions
and the reports (docs/testing.md)."""

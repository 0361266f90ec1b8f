"""``hil identify``'s log side: a controller's CAN log decoded through the DBC into the fit's
signals (:mod:`hil.identify.logsignals`), and the identified machine file written in the format
of ``controller/params/machine_table2.toml`` (:mod:`hil.identify.machinefile`). The fit itself
is pure math in :mod:`plant_emulator.identify` (docs/identification.md)."""

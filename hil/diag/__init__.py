"""J1939-73 diagnostics and the one fault memory (docs/spec/diagnostics.md): the DTC table
(:mod:`hil.diag.dtc`), the fault memory both DM1/DM2 and UDS read (:mod:`hil.diag.memory`),
the DM1/DM2/DM3/DM11 messages (:mod:`hil.diag.dm`), the feeder that hands the tick's
faults to the memory off the tick thread (:mod:`hil.diag.feed`) and the sidecar that runs
both beside a service (:mod:`hil.diag.sidecar`)."""

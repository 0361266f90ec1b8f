"""The composition root: builds a running controller service from a configuration.

:func:`~hil.app.assembly.build_service` is the one place a
:class:`~hil.service.service.ControllerService` is put together (codec, controller, the
supervisory limits from the parameter set, the control period from its ``dt_s``, the clock,
the CAN log, the tick log and the telemetry); ``hil controller``, the demo, the
co-simulation, the replay and the benchmarks all build theirs here. It may import the
service, telemetry, deploy, emulator, can, faults, runs, rt and common packages (the layer
table: docs/spec/architecture.md); only the harness, the benchmarks and the commands import it.
"""

from hil.app.assembly import (
    CanLog,
    RunningService,
    ServiceSetup,
    TelemetrySetup,
    build_service,
    input_bus,
)

__all__ = ["CanLog", "RunningService", "ServiceSetup", "TelemetrySetup", "build_service",
           "input_bus"]

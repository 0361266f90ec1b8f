"""One builder of a running controller service: :func:`build_service`.

From a :class:`ServiceSetup` (parameter set, controller kind, service settings, DBC, lockstep
or real time, tick log, CAN log, telemetry) and a bus it builds, in this order: the codec,
the clock (virtual in lockstep, monotonic in real time), the bus (wrapped in the CAN log's
:class:`~hil.can.logtap.LoggingBus` when asked), the tick log, the telemetry, the controller
(:func:`controller.factory.make_controller`) and the
:class:`~hil.service.service.ControllerService`, which always applies the parameter set's
supervisory limits and ticks at its ``dt_s``. The :class:`RunningService` it returns starts,
runs, stops and closes the whole: the neutral command and the final status first, then the
bus (the CAN log written out), the telemetry it opened, the tick log.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import can

from controller.factory import make_controller
from controller.nominal import NominalModel, apply_model, table2_model
from controller.params import ControllerParams
from hil.can import frames
from hil.can.bus import id_filters, open_bus
from hil.can.codec import Codec
from hil.can.logtap import DEFAULT_QUEUE_FRAMES
from hil.can.routes import Routes
from hil.rt.clock import Clock, MonotonicClock, VirtualClock
from hil.service.config import check_fault_reaction
from hil.service.service import ControllerService, ServiceConfig, TickRecord
from hil.service.ticklog import TickRecorder, fanout
from hil.telemetry.service import ServiceTelemetry, service_telemetry
from hil.telemetry.zenoh_config import ZenohOptions

__all__ = ["BusSource", "CanLog", "RunningService", "ServiceSetup", "Sidecar",
           "SidecarFactory", "TelemetrySetup", "build_service", "input_bus"]

log = logging.getLogger("hil.app")

#: what the service's bus comes from: an open bus, or a function of the codec and the clock
#: that opens one (its filters from the codec's frame ids, a fault injector on the clock)
BusSource = can.BusABC | Callable[[Codec, Clock], can.BusABC]


class Sidecar(Protocol):
    """A protocol node beside the control loop (J1939 network management, UDS, XCP): it
    registers its PGNs on the service's :class:`~hil.can.routes.Routes` when it is made and
    does its work on its own thread between :meth:`start` and :meth:`close`."""

    def start(self) -> None: ...

    def close(self) -> None: ...


#: makes a sidecar for the built service (its routes are ``service.routes``)
SidecarFactory = Callable[[ControllerService], Sidecar]


@dataclass(frozen=True)
class CanLog:
    """Record every CAN frame the service receives and sends (``hil controller --log``)."""

    path: Path  #: the log file; its suffix picks the format (hil/can/logtap.py)
    queue_frames: int = DEFAULT_QUEUE_FRAMES  #: frames queued for the writer at most
    channel: str | None = None  #: the channel name written into the log


@dataclass(frozen=True)
class TelemetrySetup:
    """The service's Zenoh telemetry: opened by the builder, closed by
    :meth:`RunningService.close` (off: a null publisher, the same code path)."""

    options: ZenohOptions = field(default_factory=ZenohOptions)
    machine_id: str = "excavator-1"
    enabled: bool = True
    #: listen here when the options give no endpoint at all (a free port if it is taken)
    fallback_listen: str | None = None


@dataclass(frozen=True)
class ServiceSetup:
    """What a controller service is built from. ``params`` is required: the control period
    is its ``dt_s`` [s] and the supervisory limits are its ``[limits]``."""

    params: ControllerParams
    controller: str = "arc"  #: controller.factory.CONTROLLER_KINDS
    config: ServiceConfig = field(default_factory=ServiceConfig)
    dbc: Path | None = None  #: the DBC (None: the shipped dbc/excavator_swing.dbc)
    lockstep: bool = False  #: one tick per sensor set on virtual time (else real time)
    tick_log: Path | None = None  #: stream every tick to this CSV (hil/service/ticklog.py)
    can_log: CanLog | None = None
    telemetry: TelemetrySetup | None = None  #: None: no telemetry opened here
    #: names the settings in a refused fault reaction time (a file, or what was used)
    config_source: str = "controller service settings"
    #: protocol nodes beside the loop, made after the service in this order, started by
    #: :meth:`RunningService.start` and closed (in reverse) before the bus is shut down
    sidecars: tuple[SidecarFactory, ...] = ()
    #: the controller's nominal model (``--model FILE``, controller.nominal): its inertia
    #: polynomials and the Table 2 values ``params`` builds on; None: Table 2
    model: NominalModel | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.params, ControllerParams):
            raise TypeError("ServiceSetup: params must be a ControllerParams (the parameter "
                            "set: controller.params.load_controller_params()), got "
                            f"{type(self.params).__name__}")


def input_bus(interface: str, channel: str, **kwargs: Any) -> Callable[[Codec, Clock],
                                                                         can.BusABC]:
    """A :data:`BusSource` that opens ``interface``/``channel`` receiving only the service's
    input frames (identifier filters from the codec)."""

    def open_(codec: Codec, _clock: Clock) -> can.BusABC:
        ids = [codec.frame_id(n) for n in frames.INPUTS]
        return open_bus(interface, channel, can_filters=id_filters(ids), **kwargs)

    return open_


@dataclass
class RunningService:
    """A built service and what it owns; :meth:`close` tears it down in order."""

    service: ControllerService
    setup: ServiceSetup
    codec: Codec
    clock: Clock
    bus: can.BusABC  #: the bus the service uses (the CAN log's wrapper when there is one)
    ticklog: TickRecorder | None
    telemetry: ServiceTelemetry | None  #: the telemetry the service feeds (opened or given)
    endpoint: str = "off"  #: where the opened telemetry listens or connects
    owns_telemetry: bool = False  #: opened by the builder: closed by :meth:`close`
    sidecars: list[Sidecar] = field(default_factory=list)  #: ServiceSetup.sidecars, made
    closed: bool = False

    @property
    def params(self) -> ControllerParams:
        """The parameter set the service runs: ``setup.params`` with ``setup.model``
        applied (controller.nominal.apply_model)."""
        return self.service.params

    def start(self) -> None:
        """Announce the start (:meth:`ControllerService.start`), then start the sidecars."""
        self.service.start()
        for sidecar in self.sidecars:
            sidecar.start()

    def run(self, duration_s: float | None = None, idle_timeout_s: float | None = None
            ) -> None:
        """Tick until stopped: lockstep (``idle_timeout_s`` [s] without sensor frames ends
        it) or real time; ``duration_s`` [s] of wall time at most (None: until stopped)."""
        if self.setup.lockstep:
            self.service.run_lockstep(idle_timeout_s=idle_timeout_s, duration_s=duration_s)
        else:
            self.service.run_realtime(duration_s=duration_s)

    def stop(self) -> None:
        """Ask the run loop to end (from any thread, a signal handler)."""
        self.service.stop_event.set()

    def close(self, settle_s: float = 0.0) -> None:
        """The neutral valve command and a final status, ``settle_s`` [s] for them to leave,
        then the bus shut down (a CAN log written out), the telemetry this builder opened
        closed and the tick log flushed. Each step runs even when one before it failed;
        a second call does nothing."""
        if self.closed:
            return
        self.closed = True
        try:
            self.service.close()
            if settle_s > 0.0:
                time.sleep(settle_s)
        finally:
            for sidecar in reversed(self.sidecars):
                try:
                    sidecar.close()
                except Exception:
                    log.exception("closing %s failed", type(sidecar).__name__)
            try:
                self.bus.shutdown()
            finally:
                try:
                    if self.owns_telemetry and self.telemetry is not None:
                        self.telemetry.close()
                finally:
                    if self.ticklog is not None:
                        self.ticklog.close()

    @property
    def write_error(self) -> str | None:
        """The first record that could not be written (the CAN log, then the tick log), or
        None."""
        errors = [getattr(self.bus, "error", None),
                  self.ticklog.stream.error if self.ticklog is not None else None]
        return next((e for e in errors if e), None)


def build_service(
    setup: ServiceSetup,
    bus: BusSource,
    *,
    on_tick: Sequence[Callable[[TickRecord], None] | None] = (),
    on_event: Sequence[Callable[[str, dict], None] | None] = (),
    telemetry: ServiceTelemetry | None = None,
    telemetry_extra: Mapping[str, Any] | None = None,
    clock: Clock | None = None,
) -> RunningService:
    """The service of ``setup`` on ``bus`` (an open bus, or :func:`input_bus` and the like:
    opened here after the settings were checked); the bus is shut down if the build fails.

    Tick sinks are called in this order: the tick log, ``on_tick``, the telemetry; event
    sinks: ``on_event``, the telemetry. ``telemetry``: a telemetry the caller made and
    closes (instead of ``setup.telemetry``, which this opens and :meth:`RunningService.close`
    closes); either is attached to the service with ``telemetry_extra`` in its status.
    ``clock``: the service's clock (default: a virtual one in lockstep, else monotonic).
    """
    try:
        # the nominal model first: a bad machine file is refused before a bus is opened
        params = apply_model(setup.params, setup.model)
        if telemetry is not None and setup.telemetry is not None:
            raise ValueError("build_service: give either setup.telemetry or telemetry, "
                             "not both")
        codec = Codec(setup.dbc)
        # a refused configuration stops here, before a bus, a log or a session is opened
        check_fault_reaction(setup.config, {n: codec.cycle_time_s(n) for n in frames.INPUTS},
                             params.dt_s, setup.config_source, str(codec.path))
    except BaseException:
        if isinstance(bus, can.BusABC):  # the caller's open bus: this build owned it
            bus.shutdown()
        raise
    if clock is None:
        clock = VirtualClock() if setup.lockstep else MonotonicClock()
    service_bus = raw_bus = bus if isinstance(bus, can.BusABC) else bus(codec, clock)
    sidecars: list[Sidecar] = []
    ticklog: TickRecorder | None = None
    owned: ServiceTelemetry | None = None
    try:
        if setup.can_log is not None:
            from hil.can.logtap import LoggingBus

            service_bus = LoggingBus(service_bus, setup.can_log.path,
                                     clock=clock.now if setup.lockstep else None,
                                     queue_frames=setup.can_log.queue_frames,
                                     channel=setup.can_log.channel)
        if setup.tick_log is not None:
            ticklog = TickRecorder(setup.tick_log)
            if not setup.lockstep:  # its writer woken at every row: one row's GIL at a time
                ticklog.stream.notify_every = 1  # (docs/realtime.md, stalls of the host)
        endpoint = "off"
        if setup.telemetry is not None:
            t = setup.telemetry
            owned, endpoint = service_telemetry(t.options, t.machine_id, t.enabled,
                                                fallback_listen=t.fallback_listen)
            telemetry = owned
        ticks = [ticklog, *on_tick, telemetry.on_tick if telemetry is not None else None]
        events = [e for e in (*on_event, telemetry.on_event if telemetry is not None else None)
                  if e is not None]
        # the model's inertia polynomials (none given: the controller's own, Table 2)
        controller = (make_controller(setup.controller, params) if setup.model is None
                      else make_controller(setup.controller, params, setup.model.machine))
        service = ControllerService(
            service_bus, codec, controller, clock, params,
            config=setup.config,
            on_tick=fanout(*ticks) if any(s is not None for s in ticks) else None,
            on_event=_event_fanout(events) if events else None)
        if telemetry is not None:
            model = (setup.model or table2_model()).record()
            telemetry.attach(service, params, setup.controller, codec.path,
                             extra={"model": model, **(telemetry_extra or {})})
        for make in setup.sidecars:
            sidecars.append(make(service))
        _let_routes_through(raw_bus, service.routes)
    except BaseException:
        try:
            for sidecar in reversed(sidecars):
                sidecar.close()
            service_bus.shutdown()
        finally:
            if owned is not None:
                owned.close()
            if ticklog is not None:
                ticklog.close()
        raise
    return RunningService(service, setup, codec, clock, service_bus, ticklog, telemetry,
                          endpoint=endpoint, owns_telemetry=owned is not None,
                          sidecars=sidecars)


def _let_routes_through(bus: can.BusABC, routes: Routes) -> None:
    """Add the routed protocols' receive filters to a bus that filters (one opened by
    :func:`input_bus`); a bus without filters passes every frame already."""
    current = bus.filters
    if routes and current:
        bus.set_filters([*current, *routes.filters()])


def _event_fanout(sinks: Sequence[Callable[[str, dict], None]]) -> Callable[[str, dict], None]:
    """One ``on_event`` sink that calls each of ``sinks`` in order."""
    if len(sinks) == 1:
        return sinks[0]
    live = tuple(sinks)

    def call(kind: str, fields: dict) -> None:
        for sink in live:
            sink(kind, fields)

    return call

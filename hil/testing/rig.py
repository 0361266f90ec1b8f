"""The rig of a user's HIL test: the plant emulator and the controller service on one bus, the
stimuli on the plant's timeline, the run's observations and the assertions on them.

A :class:`Rig` is configured (:class:`RigConfig`: scenario, machine, parameter set, sensors,
mode, bus), given its stimuli (:meth:`Rig.operator`, :meth:`Rig.payload_step`,
:meth:`Rig.slope_step`, :meth:`Rig.inject` with every fault of ``hil faults``,
:meth:`Rig.send_frame`), run once (:meth:`Rig.run`, or the first observation or assertion
runs it), then read (:attr:`Rig.series`, :meth:`Rig.dataframe`, :attr:`Rig.ctrl_status`,
:attr:`Rig.events`, :attr:`Rig.dtcs`) and checked (:meth:`Rig.expect_state`,
:meth:`Rig.expect_signal`, :meth:`Rig.expect_no_reject`; hil/testing/expect.py).

Modes (docs/testing.md):

- ``lockstep`` (the default): the deterministic co-simulation (:mod:`hil.harness.cosim`) in
  this process on one thread and virtual time, its two nodes on a bus of the configured
  interface (``swinghil`` by default, a channel of this rig's own): repeatable to the bit,
  as fast as the machine goes;
- ``realtime``: :func:`hil.harness.demo.run_demo`, the plant emulator in its own process on the
  bus, the service in this one at 200 Hz on the wall clock;
- ``external``: only the plant emulator, in real time in its own process, on the configured
  bus and channel; the controller is whatever answers there (an ECU), observed from the bus
  alone (:mod:`hil.testing.external`).

Faults are the fault plan of :mod:`hil.faults.plan` (the same kinds, texts and checks as
``hil faults`` and ``hil demo --fault``); frame faults on VALVE_CMD act on the controller's
side (lockstep only).
"""

from __future__ import annotations

import contextlib
import functools
import itertools
import math
import os
import shutil
import tempfile
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from hil.can import frames
from hil.faults.inject import TIME_EPS_S, FaultError
from hil.faults.plan import FaultPlan, fault_windows, parse_fault_text, plant_side_plan

__all__ = ["MODES", "Rig", "RigConfig", "RigError", "RigObservations"]

#: how a rig runs (module docstring)
MODES = ("lockstep", "realtime", "external")
#: the interface a rig's bus is on unless configured (hil/can/udsbus.py)
DEFAULT_INTERFACE = "swinghil"
#: the co-simulation's in-process bus (hil/can/memorybus.py, what ``hil faults`` runs on):
#: lockstep only, no sockets, nothing outside the test's process can join it
MEMORY_INTERFACE = "memory"
#: frames the rig's bus tap keeps in memory at most (a 10 s run sends about 14 000)
TAP_MAX_FRAMES = 2_000_000
#: a step "to the end" lasts this long past the run's end [s] (so it never ends inside it)
TO_THE_END_MARGIN_S = 1.0
#: the plant's RK4 step in the external mode's plant process [s] (hil demo's and hil
#: emulator's default)
PLANT_DT_S = 0.0005
_rigs = itertools.count()


class RigError(ValueError):
    """A rig cannot be set up or used as asked (one line: what and what to do)."""

    user_error = True


@dataclass(frozen=True)
class RigConfig:
    """What a rig runs: the fixture ``rig_config`` (defaults from the command line, the
    ``@pytest.mark.hil(...)`` keywords on top), or built directly."""

    scenario: str = "paper-flat"  #: a built-in scenario name or a scenario TOML file
    params: str = "arc-n"  #: a parameter set name (controller/params) or a .toml file
    controller: str = "arc"  #: controller.factory.CONTROLLER_KINDS
    sensors: str = "scenario"  #: the scenario's [sensors], or a preset: ideal, realistic, machine
    machine: str | None = None  #: the emulated machine file (None: the scenario's)
    seed: int = 0  #: sensor noise seed
    duration_s: float | None = None  #: the run's length [s] (None: the scenario's)
    mode: str = "lockstep"  #: MODES
    interface: str = DEFAULT_INTERFACE  #: the python-can interface of the rig's bus
    channel: str | None = None  #: the bus channel (None: a fresh one for this rig)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise RigError(f"rig mode {self.mode!r}: allowed {', '.join(MODES)}")
        if self.duration_s is not None and not (math.isfinite(self.duration_s)
                                                and self.duration_s > 0.0):
            raise RigError(f"rig duration_s must be a number > 0 [s], got {self.duration_s!r}")
        if self.interface == MEMORY_INTERFACE and self.mode != "lockstep":
            raise RigError(f"rig interface {MEMORY_INTERFACE!r} is the co-simulation's bus in "
                           f"the test's process: mode='lockstep' only (mode {self.mode!r} needs "
                           "a bus other processes join: swinghil or socketcan)")
        if self.mode == "external" and not self.channel:
            raise RigError("rig mode 'external' needs the bus channel the controller (the ECU) "
                           "is on: --hil-channel CHANNEL (and --hil-interface) or channel=")

    def with_(self, **changes: Any) -> RigConfig:
        """A copy with ``changes`` (unknown keys: one line naming the allowed ones)."""
        allowed = tuple(RigConfig.__dataclass_fields__)
        unknown = [k for k in changes if k not in allowed]
        if unknown:
            from purekit.suggest import did_you_mean

            raise RigError(f"rig option {unknown[0]!r}{did_you_mean(unknown[0], allowed)}: "
                           f"allowed {', '.join(allowed)}")
        return replace(self, **changes)


@dataclass
class RigObservations:
    """What a run left (:attr:`Rig.observed`)."""

    #: the joined time series: one row per control period (tick beside the plant's truth at
    #: the sample it used), every column of timeseries.csv (docs/outputs.md)
    series: dict[str, np.ndarray]
    metrics: dict[str, Any]
    events: list[tuple[float, str, dict[str, Any]]]  #: (t [s], kind, fields) service events
    frames: list[tuple[float, int, bool, bytes, str]]  #: (t [s], id, extended, data, "rx"/"tx")
    rejects: dict[str, int]  #: the controller's rejects per reason (unknown_id included)
    plant_rejects: dict[str, int] | None  #: the plant's VALVE_CMD rejects per reason
    fault_edges: list[tuple[float, str, str | None, str]]  #: (t, kind, target, begin/end)
    dtcs: dict[str, dict[str, Any]]  #: fault memory: DTC key -> first/last time, SPN/FMI, UDS
    folder: Path
    dt_s: float  #: the control period [s]
    complete: bool
    #: lockstep: every tick that sent a neutral VALVE_CMD or was not ACTIVE, ``(t [s],
    #: {input it flagged stale or invalid: arrival of its newest valid frame [s]})``, for
    #: the measured fault reaction (hil/testing/expect.py reaction_time); None: not observed
    reactions: list[tuple[float, dict[str, float]]] | None = None
    #: the service's fault reaction bound for its configuration [s] (NaN: not observed)
    reaction_bound_s: float = math.nan


class Rig:
    """One test's rig (module docstring). ``folder``: where its run files go (the
    fixture: the test's own temporary folder); close it with :meth:`close` (the fixture
    does, whatever the test did)."""

    def __init__(self, config: RigConfig | None = None, folder: Path | None = None) -> None:
        self.config = config or RigConfig()
        self._own_folder = folder is None
        self.folder = Path(folder) if folder is not None else Path(
            tempfile.mkdtemp(prefix="hil-rig-"))
        self.folder.mkdir(parents=True, exist_ok=True)
        self.channel = self.config.channel or (
            f"rig-{os.getpid()}-{next(_rigs)}-{os.environ.get('PYTEST_XDIST_WORKER', 'main')}")
        self._operator: tuple[list[tuple[float, float]], str] | None = None
        self._fault_texts: list[str] = []
        self._raw: list[tuple[float, int, bytes, bool]] = []
        self.observed: RigObservations | None = None
        #: what the assertions looked at, for the report: (signal or "state", window, bound,
        #: failed at (t, value) or None, the assertion's text)
        self.checks: list[dict[str, Any]] = []
        self._scenario: Any = None
        self._closed = False
        self._dtc_error: str | None = None  #: external: why the fault memory was not read

    # -- configuration -----------------------------------------------------------------

    def _not_run(self, what: str) -> None:
        if self.observed is not None:
            raise RigError(f"rig.{what}: the rig has run already; give every stimulus before "
                           "rig.run() and the first observation or expect_*")

    @property
    def scenario(self) -> Any:
        """The scenario as this rig runs it (config, machine, duration, operator applied)."""
        if self._scenario is None:
            self._scenario = self._build_scenario()
        return self._scenario

    def _scenario_data(self) -> tuple[dict[str, Any], Path]:
        from plant_emulator.scenario import ScenarioError, load_scenario
        from purekit.tomlfile import read_toml

        base = load_scenario(self.config.scenario)
        src = Path(base.source)
        data = dict(read_toml(src, ScenarioError))
        if self.config.duration_s is not None:
            data["duration_s"] = float(self.config.duration_s)
        if self.config.machine is not None:
            machine = Path(self.config.machine)
            if not machine.is_file():
                raise RigError(f"rig machine {self.config.machine}: no such file (a machine "
                               "file like plant_emulator/machine.toml)")
            data["machine"] = str(machine.resolve())
        if self._operator is not None:
            points, interpolation = self._operator
            data["operator"] = {"interpolation": interpolation,
                                "points": [[float(t), float(w)] for t, w in points]}
        return data, src.parent

    def _build_scenario(self) -> Any:
        from plant_emulator.scenario import scenario_from_dict

        data, base_dir = self._scenario_data()
        sc = scenario_from_dict(data, f"rig scenario ({self.config.scenario})",
                                base_dir=base_dir)
        if self.config.sensors != "scenario":
            from plant_emulator.sensors import PRESETS, SensorConfig

            if self.config.sensors not in PRESETS:
                raise RigError(f"rig sensors {self.config.sensors!r}: allowed scenario, "
                               f"{', '.join(PRESETS)}")
            sc = replace(sc, sensors=SensorConfig.preset(self.config.sensors))
        return sc

    def operator(self, points: Sequence[tuple[float, float]], interpolation: str = "step"
                 ) -> Rig:
        """The operator's command profile in place of the scenario's: ``points`` of
        ``(t [s], omega_input [rad/s])``, times increasing; ``interpolation`` "step" (hold
        each value from its time on) or "linear" (plant_emulator/scenario.py)."""
        self._not_run("operator")
        self._operator = ([(float(t), float(w)) for t, w in points], interpolation)
        self._scenario = None
        self.scenario  # noqa: B018 - checked now: the error names this call
        return self

    def payload_step(self, at: float, delta_1000kg: float, duration: float | None = None
                     ) -> Rig:
        """The payload changes by ``delta_1000kg`` [1000 kg] at ``at`` [s] of plant time,
        for ``duration`` [s] (None: to the end): the plant fault ``payload``."""
        return self.inject("payload", at=at, duration=self._until_end(at, duration),
                           param=delta_1000kg)

    def slope_step(self, at: float, slope_deg: float, duration: float | None = None) -> Rig:
        """The ground slope becomes ``slope_deg`` [deg] at ``at`` [s] for ``duration`` [s]
        (None: to the end): the plant fault ``slope``."""
        return self.inject("slope", at=at, duration=self._until_end(at, duration),
                           param=slope_deg)

    def _until_end(self, at: float, duration: float | None) -> float:
        if duration is not None:
            return duration
        # "to the end": past the run's last period (a fault's duration must be finite)
        return self.scenario.duration_s + TO_THE_END_MARGIN_S - at

    def inject(self, fault: str, at: float | None = None, duration: float | None = None,
               param: float | None = None) -> Rig:
        """Schedule one fault of ``hil faults`` (hil/faults/plan.py, docs/faults.md):
        ``fault`` is ``KIND[:TARGET]`` with ``at`` [s] and ``duration`` [s] (``param``: the
        kind's parameter), or the whole text ``KIND[:TARGET]@START+DURATION[=PARAM]``.
        Frame faults on VALVE_CMD act on the controller's frames."""
        self._not_run("inject")
        if "@" in fault:
            if at is not None or duration is not None or param is not None:
                raise RigError(f"rig.inject({fault!r}): the text has its times already; give "
                               "either KIND[:TARGET] with at=, duration= or the whole text")
            text = fault
        else:
            if at is None or duration is None:
                raise RigError(f"rig.inject({fault!r}): give at= and duration= [s], e.g. "
                               f"rig.inject({fault!r}, at=2.0, duration=0.1)")
            text = f"{fault}@{float(at)!r}+{float(duration)!r}"
            if param is not None:
                text += f"={float(param)!r}"
        try:
            self._split(parse_fault_text(text))  # checked now: the error names this call
        except FaultError as exc:
            raise RigError(f"rig.inject: {exc}") from None
        self._fault_texts.append(text)
        return self

    def send_frame(self, at: float, arbitration_id: int, data: bytes,
                   is_extended_id: bool = True) -> Rig:
        """Send one raw frame on the rig's bus at ``at`` [s] of plant time: lockstep from the
        plant's node at that period; real time from a bus member of the rig's own once the
        plant's frames on the bus say its clock reached ``at`` (within about a period:
        ``rig.observed.frames`` has when it went out on the plant's clock)."""
        self._not_run("send_frame")
        if self.config.mode == "external":
            raise RigError("rig.send_frame: in mode 'external' the plant process sends only its "
                           "own frames; raw frames need mode='lockstep' or 'realtime'")
        if not 0 <= int(arbitration_id) < (1 << (29 if is_extended_id else 11)):
            raise RigError(f"rig.send_frame: identifier 0x{int(arbitration_id):X} does not fit "
                           f"{'29' if is_extended_id else '11'} bits")
        if len(bytes(data)) > 8:
            raise RigError("rig.send_frame: at most 8 data bytes (classic CAN)")
        self._raw.append((float(at), int(arbitration_id), bytes(data), bool(is_extended_id)))
        return self

    def _split(self, plan: FaultPlan) -> FaultPlan:
        """VALVE_CMD frame faults moved to the controller's side."""
        ctrl = tuple(f for f in plan.frame if f.message == "VALVE_CMD")
        if ctrl and self.config.mode == "external":
            raise RigError("rig.inject: faults on VALVE_CMD act on the controller's side, which "
                           "in mode 'external' is the ECU's: the rig injects the plant's frames' "
                           "faults only")
        if ctrl and self.config.mode != "lockstep":
            raise RigError("rig.inject: faults on VALVE_CMD (the controller's frames) need "
                           "mode='lockstep'; in real time the plant injects its own frames' "
                           "faults only")
        return FaultPlan(frame=tuple(f for f in plan.frame if f.message != "VALVE_CMD"),
                         sensor=plan.sensor, plant=plan.plant, controller=ctrl)

    def plan(self) -> FaultPlan:
        """Every fault of this rig (its scenario's ``[[faults]]`` and the injected ones),
        checked against the DBC and the scenario's length."""
        from hil.can.codec import Codec

        whole = FaultPlan()
        for text in self._fault_texts:
            whole = whole + self._split(parse_fault_text(text))
        plant_texts = [t for t in self._fault_texts if ":VALVE_CMD@" not in t]
        try:
            plant_side_plan(self.scenario, plant_texts, Codec())
        except FaultError as exc:
            raise RigError(f"rig: {exc}".replace("--fault: ", "")) from None
        for start, _end, label in fault_windows(whole):
            if start >= self.scenario.duration_s:
                raise RigError(f"rig: fault {label} starts at {start:g} s, after the run ends "
                               f"({self.scenario.duration_s:g} s)")
        from hil.faults.plan import plan_from_tables

        return plan_from_tables(self.scenario.faults, self.scenario.source) + whole

    # -- the run -----------------------------------------------------------------------

    def run(self) -> RigObservations:
        """Run the rig once (a second call returns the same observations)."""
        if self.observed is not None:
            return self.observed
        if self._closed:
            raise RigError("rig.run: the rig is closed")
        if self.config.mode == "external":  # the ECU has its own parameters
            self.observed = self._run_external(self.plan(), self.folder / "run")
            return self.observed
        from controller.params import ControllerParamsError, load_controller_params

        try:
            params = load_controller_params(self.config.params)
        except (ControllerParamsError, OSError) as exc:
            raise RigError(f"rig params {self.config.params!r}: {exc}") from None
        plan = self.plan()
        run_dir = self.folder / "run"
        if self.config.mode == "lockstep":
            self.observed = self._run_lockstep(params, plan, run_dir)
        else:
            self.observed = self._run_realtime(params, run_dir)
        return self.observed

    def _open_pair(self) -> tuple[Any, Any]:
        from hil.can.bus import open_bus

        if self.config.interface == MEMORY_INTERFACE:  # the co-simulation's own bus
            from hil.can.memorybus import MemoryBus

            return MemoryBus(self.channel), MemoryBus(self.channel)
        c = open_bus(self.config.interface, self.channel)
        try:
            p = open_bus(self.config.interface, self.channel)
        except BaseException:
            c.shutdown()
            raise
        return c, p

    def _run_lockstep(self, params: Any, plan: FaultPlan, run_dir: Path) -> RigObservations:
        from hil.diag.dtc import dtc_by_key
        from hil.diag.feed import FaultFeed, FeedSettings
        from hil.diag.memory import FaultMemory
        from hil.harness.cosim import run_cosim
        from hil.testing.tap import BusTap

        scenario = self.scenario
        raw = sorted(self._raw)
        feed_box: list[FaultFeed] = []
        dtc_seen: dict[str, dict[str, Any]] = {}
        by_key = dtc_by_key()
        reactions: list[tuple[float, dict[str, float]]] = []
        watched = [(n, frames.fault_bit(n, "stale") | frames.fault_bit(n, "invalid"))
                   for n in frames.INPUTS]

        def on_service(service: Any) -> None:
            tap.clock = service.clock.now
            memory = FaultMemory(None)
            feed_box.append(FaultFeed(service, memory, settings=FeedSettings(),
                                      clock=service.clock.now, monotonic=service.clock.now))
            memory.new_operation_cycle()

        # the feed's passes as a running service's feed thread makes them (hil/diag/feed.py):
        # at a change the tick handed over, else every poll_s; between passes the memory
        # holds, the active DTCs stay active
        passes = {"handed": -1, "t": -math.inf, "active": ()}

        def on_tick(rec: Any) -> None:
            feed = feed_box[0]
            feed.on_tick(rec)
            if (feed.handed != passes["handed"]
                    or rec.t_mono - passes["t"] >= feed.settings.poll_s - TIME_EPS_S):
                feed.step()
                passes.update(handed=feed.handed, t=rec.t_mono,
                              active=tuple(r.defn.key for r in feed.memory.active()))
            if rec.command is None or rec.state != frames.State.ACTIVE:  # by value
                latest = feed.service.inputs.latest  # not commanding: the reaction's end
                reactions.append((rec.t_mono, {
                    n: latest[n].t_rx if n in latest else math.nan
                    for n, bits in watched if rec.faults & bits}))
            for k in passes["active"]:
                if k not in dtc_seen:
                    d = by_key[k]
                    dtc_seen[k] = {"key": k, "spn": d.spn, "fmi": d.fmi,
                                   "uds_dtc": f"0x{d.uds_dtc:06X}", "first_t_s": rec.t_mono}
                dtc_seen[k]["last_t_s"] = rec.t_mono

        def plant_hook(emu: Any, t: float) -> None:
            import can

            while raw and raw[0][0] <= t + TIME_EPS_S:
                _at, fid, data, ext = raw.pop(0)
                emu.bus.send(can.Message(arbitration_id=fid, data=data, is_extended_id=ext,
                                         timestamp=t))

        bus_c, inner_p = self._open_pair()
        tap = BusTap(inner_p, max_frames=TAP_MAX_FRAMES)
        try:
            res = run_cosim(scenario, params, self.config.controller,
                            sensors=scenario.sensors, seed=self.config.seed, out_dir=run_dir,
                            plan=plan, plant_hook=plant_hook if raw else None,
                            on_tick=on_tick, on_service=on_service, buses=(bus_c, tap),
                            timeseries=False)  # the joined series is rig.series, in memory
        finally:
            for b in (bus_c, tap):
                _shutdown(b)
            self._remove_channel()
        emu = res.emulator
        return RigObservations(
            series=dict(res.run.columns), metrics=dict(res.run.metrics), events=res.events,
            frames=tap.frames, rejects=codec_totals(res.service.codec),
            plant_rejects=emu.rejected if emu is not None else None,
            fault_edges=list(res.fault_log), dtcs=dtc_seen, folder=res.folder,
            dt_s=params.dt_s, complete=bool(res.complete), reactions=reactions,
            reaction_bound_s=float(res.service.fault_reaction.bound_s))

    def _scenario_file(self) -> Any:
        """The scenario written as a file for a plant process (``scenario.toml`` in the rig's
        folder), loaded back."""
        from hil.testing.tomlwrite import toml_text
        from plant_emulator.scenario import load_scenario

        scenario_file = self.folder / "scenario.toml"
        data, _base = self._scenario_data()
        data["name"] = self.scenario.name
        if self.config.sensors != "scenario":
            data["sensors"] = {"preset": self.config.sensors}
        scenario_file.write_text(toml_text(data))
        return load_scenario(scenario_file)

    def _run_realtime(self, params: Any, run_dir: Path) -> RigObservations:
        from hil.can.codec import Codec
        from hil.diag.feed import FeedSettings
        from hil.diag.memory import FaultMemory
        from hil.diag.sidecar import DiagSidecar
        from hil.harness.demo import run_demo
        from hil.testing.tap import BusMonitor, RawSender

        scenario = self._scenario_file()
        events: list[tuple[float, str, dict[str, Any]]] = []
        monitor = BusMonitor(self.config.interface, self.channel, max_frames=TAP_MAX_FRAMES)
        codec = Codec()
        raw = RawSender(self.config.interface, self.channel, self._raw, monitor,
                        {codec.frame_id(n): codec.cycle_time_s(n) for n in frames.INPUTS}
                        ) if self._raw else None
        diag: list[Any] = []

        def fault_memory(service: Any) -> Any:
            """The service's fault memory fed as the gateway's diagnostics feed it (off the
            tick thread), its times on the monotonic clock the truth rows carry."""
            sidecar = DiagSidecar(service, FaultMemory(None), settings=FeedSettings())
            sidecar.feed.clock = time.monotonic
            diag.append(sidecar)
            return sidecar

        def on_event(kind: str, fields_: dict[str, Any]) -> None:
            # the monotonic clock both processes share: mapped to plant time after the run
            events.append((time.monotonic(), kind, fields_))

        try:
            monitor.start()
            if raw is not None:
                raw.start()
            res = run_demo(scenario, self.config.controller, params,
                           interface=self.config.interface, channel=self.channel,
                           lockstep=False, sensors=scenario.sensors, seed=self.config.seed,
                           on_event=on_event,
                           out_dir=run_dir, sensors_name="scenario",
                           realtime_defaults=False, faults=tuple(self._fault_texts),
                           sidecars=(fault_memory,))
        finally:
            if raw is not None:
                raw.close()
            monitor.close()
            self._remove_channel()
        faults = res.run.metrics.get("faults") or []
        edges = [(float(f["t_s"]), str(f["kind"]), f.get("target") or None, str(f["edge"]))
                 for f in faults]
        plant_t = _plant_time(run_dir / "truth.csv")
        events = [(plant_t(t), k, f) for t, k, f in events]
        frames_ = [(plant_t(t), *rest) for t, *rest in monitor.frames]
        metrics = dict(res.run.metrics)
        if raw is not None:
            metrics["raw_frames_sent"] = len(raw.sent)
            if raw.error or len(raw.sent) < len(self._raw):
                metrics["raw_frames_error"] = raw.error or (
                    f"{len(self._raw) - len(raw.sent)} raw frame(s) not sent: the run ended first")
        return RigObservations(
            series=dict(res.run.columns), metrics=metrics, events=events,
            frames=frames_, rejects=codec_totals(res.service.codec),
            plant_rejects=res.emulator.rejected, fault_edges=edges,
            dtcs=_memory_dtcs(diag[0].memory, plant_t, _truth_end(run_dir / "truth.csv"))
            if diag else {},
            folder=res.folder, dt_s=params.dt_s, complete=bool(res.run.metrics.get("complete")))

    def _run_external(self, plan: FaultPlan, run_dir: Path) -> RigObservations:
        """Only the plant, in real time in its own process; the controller observed from the
        bus (module docstring, :mod:`hil.testing.external`)."""
        from hil.can.codec import Codec
        from hil.harness.demo import _plant_in_process  # the demo's plant process, as is
        from hil.runs.join import read_csv
        from hil.testing import external as ext
        from hil.testing.tap import BusMonitor

        scenario = self._scenario_file()
        run_dir.mkdir(parents=True, exist_ok=True)
        cfg = self.config
        codec = Codec()
        status_id, plant_id = codec.frame_id("CTRL_STATUS"), codec.frame_id("SWING_STATE")
        monitor = BusMonitor(cfg.interface, self.channel, max_frames=TAP_MAX_FRAMES)
        scan = {"next": 0, "plant": False}

        def fresh() -> bool:
            """The plant's frames are on the bus and a later CTRL_STATUS says every input
            is fresh (the poller's cue to clear the fault memory)."""
            new = monitor.frames[scan["next"]:]
            scan["next"] += len(new)
            for f in new:
                if f[1] == plant_id:
                    scan["plant"] = True
                elif f[1] == status_id and scan["plant"] and any(
                        ext.inputs_fresh(v) for _t, v in ext.decode_all([f], "CTRL_STATUS")):
                    return True
            return False

        poller = ext.DtcPoller(cfg.interface, self.channel, fresh)
        try:
            monitor.start()
            try:
                poller.start()
            except Exception as exc:  # noqa: BLE001 - the run goes on; rig.dtcs says why
                poller.error = f"the UDS tester could not start: {type(exc).__name__}: {exc}"
            emu = _plant_in_process(None, scenario, "scenario", PLANT_DT_S, cfg.seed, None,
                                    run_dir, cfg.interface, self.channel, None, 1.0, {}, None,
                                    "excavator-1", tuple(self._fault_texts))
        finally:
            poller.close()
            monitor.close()
        try:
            truth = {k: np.asarray(v, dtype=float)
                     for k, v in read_csv(run_dir / "truth.csv").items()}
        except (OSError, KeyError, ValueError, StopIteration):
            truth = {}
        mono = truth.get("t_mono")
        if mono is None or mono.size == 0:
            raise RigError(f"rig mode 'external': the plant process left no truth rows "
                           f"({emu.failed or 'no error'}; its log: {run_dir / 'emulator.log'})")
        status = ext.decode_all(monitor.frames, "CTRL_STATUS")
        if not any(mono[0] <= t <= mono[-1] for t, _v in status):
            raise RigError(f"rig mode 'external': no CTRL_STATUS on {cfg.interface} channel "
                           f"{self.channel} while the plant ran: is the controller (the ECU) on "
                           "this bus and sending?")
        plant_t = _plant_time(run_dir / "truth.csv")
        series = {"t": truth["t"], **{k: v for k, v in truth.items() if k != "t"},
                  "state": ext.status_series(mono, status)}
        self._dtc_error = poller.error
        period = codec.cycle_time_s("SWING_STATE")
        complete = not emu.failed and emu.sim_s + TIME_EPS_S >= (
            round(scenario.duration_s / period) * period)
        metrics: dict[str, Any] = {
            "mode": "external", "complete": complete, "sim_seconds": emu.sim_s,
            "wall_seconds": emu.wall_s, "plant_in_own_process": True,
            "plant_clock_slips": emu.slips, "ctrl_status_frames": len(status),
            "dtc_polls": len(poller.polls), "uds_error": poller.error,
            "fault_memory_cleared_at_s": (plant_t(poller.cleared_at)
                                          if poller.cleared_at is not None else None)}
        if emu.failed:
            metrics["plant_error"] = emu.failed
        if emu.faults:
            metrics["faults"] = emu.faults
        edges = [(float(f["t_s"]), str(f["kind"]), f.get("target") or None, str(f["edge"]))
                 for f in emu.faults or []]
        return RigObservations(
            series=series, metrics=metrics, events=ext.status_events(status, plant_t),
            frames=[(plant_t(t), *rest) for t, *rest in monitor.frames],
            rejects=ext.status_rejects([(t, v) for t, v in status
                                        if mono[0] <= t <= mono[-1]]),
            plant_rejects=emu.rejected, fault_edges=edges,
            dtcs=poller.dtcs(float(mono[-1]), plant_t), folder=run_dir,
            dt_s=codec.cycle_time_s("VALVE_CMD"), complete=complete)

    def _remove_channel(self) -> None:
        """The swinghil channel's folder, once its members are gone (nothing left behind)."""
        if self.config.interface != "swinghil" or self.config.channel is not None:
            return
        from hil.can.udsbus import bus_root

        folder = bus_root() / self.channel
        with _suppress():
            for p in folder.iterdir():  # a member that died leaves its socket file
                p.unlink()
        with _suppress():
            folder.rmdir()

    def close(self) -> None:
        """Everything this rig opened is closed, its bus channel removed (a second call does
        nothing)."""
        if self._closed:
            return
        self._closed = True
        self._remove_channel()
        if self._own_folder:
            shutil.rmtree(self.folder, ignore_errors=True)

    def __enter__(self) -> Rig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- observations --------------------------------------------------------------------

    @property
    def series(self) -> dict[str, np.ndarray]:
        """The run's time series (runs the rig first): column -> array, ``t`` [s] first;
        the controller's tick beside the plant's truth (docs/outputs.md for the columns)."""
        return self.run().series

    def dataframe(self) -> Any:
        """:attr:`series` as a pandas DataFrame indexed by ``t`` (pandas must be installed)."""
        try:
            import pandas as pd
        except ImportError:
            raise RigError("rig.dataframe() needs pandas (pip install pandas); rig.series has "
                           "the same columns as numpy arrays") from None
        return pd.DataFrame(self.series).set_index("t")

    def signal(self, name: str) -> np.ndarray:
        """One column of :attr:`series` (an unknown name: one line listing the columns)."""
        cols = self.series
        if name not in cols:
            from purekit.suggest import did_you_mean

            names = [c for c in cols if c != "t"]
            if self.config.mode == "external":
                raise RigError(f"signal {name!r} is not observable in mode 'external' (the "
                               "controller is the ECU on the bus: the rig has the plant's truth "
                               "and the controller's CTRL_STATUS state)"
                               f"{did_you_mean(name, names)}; columns: {', '.join(names)}")
            raise RigError(f"signal {name!r} is not in the run's time series"
                           f"{did_you_mean(name, names)}; columns: {', '.join(names)}")
        return np.asarray(cols[name], dtype=float)

    @property
    def events(self) -> list[tuple[float, str, dict[str, Any]]]:
        """The service's events ``(t [s], kind, fields)``: state changes with their reason
        and fault bits, recoveries, ..."""
        return self.run().events

    @property
    def metrics(self) -> dict[str, Any]:
        """The run's metrics (metrics.json of a demo: RMS errors, relief time, ...)."""
        return self.run().metrics

    @property
    def ctrl_status(self) -> list[dict[str, float]]:
        """Every CTRL_STATUS frame on the bus, decoded through the DBC, ``t`` [s] added, in
        time order."""
        return self.decoded("CTRL_STATUS")

    @property
    def status(self) -> dict[str, float] | None:
        """The last CTRL_STATUS (None: none was seen)."""
        st = self.ctrl_status
        return st[-1] if st else None

    def decoded(self, message: str) -> list[dict[str, float]]:
        """Every frame of DBC ``message`` the rig's bus carried, decoded, ``t`` [s] added."""
        from hil.can.codec import Codec

        codec = Codec()
        if message not in codec.message_names:
            from purekit.suggest import did_you_mean

            raise RigError(f"message {message!r} is not in the DBC "
                           f"{did_you_mean(message, codec.message_names)}; known: "
                           f"{', '.join(codec.message_names)}")
        db = _cantools_db(str(codec.path))
        fid = codec.frame_id(message)
        out = []
        seen: set[tuple[float, bytes]] = set()
        for t, i, _ext, data, _d in self.run().frames:
            if i != fid or (t, data) in seen:
                continue
            seen.add((t, data))
            try:
                values = db.decode_message(fid, data, decode_choices=False)
            except Exception:  # noqa: BLE001 - a corrupted frame is not an observation
                continue
            out.append({"t": t, **{k: float(v) for k, v in values.items()}})
        return out

    @property
    def dtcs(self) -> dict[str, dict[str, Any]]:
        """The fault memory (hil/diag, as DM1 and UDS read it) over the run: DTC key ->
        SPN, FMI, UDS DTC, first and last time active [s] (lockstep; external: read over
        UDS during the run, hil/testing/external.py; real time: the service's fault memory,
        fed as the gateway's is, from the first occurrence to the last time present)."""
        obs = self.run()
        if self.config.mode == "external" and self._dtc_error:
            raise RigError(f"rig.dtcs: mode 'external': the fault memory could not be read: "
                           f"{self._dtc_error}")
        return obs.dtcs

    @property
    def states(self) -> tuple[np.ndarray, list[str]]:
        """``(t [s], state name per tick)`` of the run."""
        t = self.signal("t")
        st = self.signal("state")
        return t, [frames.State(int(s)).name if math.isfinite(s) else "?" for s in st]

    # -- assertions (hil/testing/expect.py) ----------------------------------------------

    def expect_state(self, state: str, *, after: float = 0.0,
                     within_cycles: int | None = None, within_s: float | None = None,
                     throughout: tuple[float, float] | None = None,
                     reason: str | None = None, then: str | None = None) -> float:
        """See :func:`hil.testing.expect.expect_state`."""
        __tracebackhide__ = True
        from hil.testing.expect import expect_state

        return expect_state(self, state, after=after, within_cycles=within_cycles,
                            within_s=within_s, throughout=throughout, reason=reason, then=then)

    def expect_signal(self, name: str, *, abs_max: float | None = None,
                      min: float | None = None, max: float | None = None,
                      rms_max: float | None = None,
                      between: tuple[float, float] | None = None) -> None:
        """See :func:`hil.testing.expect.expect_signal`."""
        __tracebackhide__ = True
        from hil.testing.expect import expect_signal

        expect_signal(self, name, abs_max=abs_max, min=min, max=max, rms_max=rms_max,
                      between=between)

    def expect_no_reject(self, ignore: Sequence[str] = ("unknown_id",)) -> None:
        """See :func:`hil.testing.expect.expect_no_reject`."""
        __tracebackhide__ = True
        from hil.testing.expect import expect_no_reject

        expect_no_reject(self, ignore=ignore)

    def expect_dtc(self, key: str, *, after: float = 0.0) -> None:
        """See :func:`hil.testing.expect.expect_dtc`."""
        __tracebackhide__ = True
        from hil.testing.expect import expect_dtc

        expect_dtc(self, key, after=after)

    def expect_no_dtc(self, *keys: str, after: float = 0.0) -> None:
        """See :func:`hil.testing.expect.expect_no_dtc`."""
        __tracebackhide__ = True
        from hil.testing.expect import expect_no_dtc

        expect_no_dtc(self, *keys, after=after)

    def reaction_time(self, after: float = 0.0) -> dict[str, Any] | None:
        """The measured fault reaction from ``after`` [s] on (lockstep): see
        :func:`hil.testing.expect.reaction_time`."""
        from hil.testing.expect import reaction_time

        return reaction_time(self, after)

    def expect_reaction(self, *, after: float, within_ms: float | None = None) -> float:
        """See :func:`hil.testing.expect.expect_reaction`."""
        __tracebackhide__ = True
        from hil.testing.expect import expect_reaction

        return expect_reaction(self, after=after, within_ms=within_ms)

    def expect_commands_match(self, reference: str | Path, *,
                              tolerance_mA: float | None = None) -> None:
        """See :func:`hil.testing.expect.expect_commands_match`."""
        __tracebackhide__ = True
        from hil.testing.expect import expect_commands_match

        expect_commands_match(self, reference, tolerance_mA=tolerance_mA)


def _plant_time(truth_csv: Path) -> Any:
    """A real-time run's monotonic clock [s] -> the plant's time [s], from the truth rows
    (each has both: ``t_mono``, when its frames went out, and ``t``); before the plant's first
    row 0, after its last row its last time (a run without truth: 0)."""
    from hil.runs.join import read_csv

    try:
        cols = read_csv(truth_csv)
        mono, t = cols["t_mono"], cols["t"]
    except (OSError, KeyError, ValueError, StopIteration):
        return lambda _x: 0.0
    if mono.size == 0:
        return lambda _x: 0.0
    return lambda x: float(np.interp(x, mono, t))


@functools.lru_cache(maxsize=4)
def _cantools_db(path: str) -> Any:
    """The DBC ``path`` parsed by cantools once per process (decoding does not change it;
    a parse costs about 0.2 s, once per observation otherwise)."""
    from hil.can.dbc import load_cantools

    return load_cantools(path)


def _truth_end(truth_csv: Path) -> float:
    """The monotonic time [s] of a real-time run's last truth row (inf: none)."""
    from hil.runs.join import read_csv

    try:
        mono = read_csv(truth_csv)["t_mono"]
    except (OSError, KeyError, ValueError, StopIteration):
        return math.inf
    return float(mono[-1]) if len(mono) else math.inf


def _memory_dtcs(memory: Any, plant_t: Any, end_mono: float) -> dict[str, dict[str, Any]]:
    """A real-time run's fault memory (its times on the monotonic clock) as ``rig.dtcs``,
    on the plant's clock: the DTCs that occurred while the plant ran (the service outlives
    the plant by its stop: its inputs then go stale), each from its first occurrence to the
    last time it was present (DtcRecord.last_t_s)."""
    out: dict[str, dict[str, Any]] = {}
    for r in memory.records():
        if r.first_t_s > end_mono:
            continue
        d = r.defn
        out[d.key] = {"key": d.key, "spn": d.spn, "fmi": d.fmi, "uds_dtc": f"0x{d.uds_dtc:06X}",
                      "first_t_s": plant_t(r.first_t_s),
                      "last_t_s": plant_t(min(r.last_t_s, end_mono)),
                      "occurrences": r.occurrences}
    return out


def codec_totals(codec: Any) -> dict[str, int]:
    """A receiver's rejects per reason (a copy)."""
    return dict(codec.reject_totals())


def _shutdown(bus: Any) -> None:
    with _suppress():
        bus.shutdown()


def _suppress() -> contextlib.suppress:
    """A shutdown or unlink that fails leaves nothing to do."""
    return contextlib.suppress(Exception)


def config_from(base: RigConfig, marks: Sequence[Mapping[str, Any]]) -> RigConfig:
    """``base`` with the keywords of each ``@pytest.mark.hil(...)`` on top, nearest last."""
    cfg = base
    for kw in marks:
        cfg = cfg.with_(**kw)
    return cfg


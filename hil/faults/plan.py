"""Every fault a run can schedule, in one place: frame and bus faults
(:class:`hil.faults.inject.Fault`, injected by a FaultInjectingBus on the plant's side), sensor
faults (:class:`SensorFault`, on the reading before it is encoded) and plant faults
(:class:`PlantFault`, a change of the true plant for a while). A :class:`FaultPlan` holds a
run's faults; :func:`parse_fault_text` reads the command-line form and
:func:`plan_from_tables` a scenario's ``[[faults]]`` tables.

Command line (``hil emulator --fault``, ``hil demo --fault``, repeatable)::

    KIND[:TARGET]@START+DURATION[=PARAM]      seconds of plant time

    drop:SWING_STATE@2+0.05     delay:VALVE_CMD@3+1=8     silent@4+0.1     flood@5+1=0.6
    stuck:omega@2+0.2           bias:p1@2+1=5             noise:omega@2+1=0.002
    payload@3+5=2               slope@3+5=10              valve_stuck@3+0.2
    pump_drop@3+2=60            leakage@3+2=10            relief_stuck@3+2=120

Scenario file::

    [[faults]]
    kind = "payload"       # any kind below
    target = ""            # message (frame faults), signal (sensor faults); "" = none/all
    start_s = 3.0
    duration_s = 5.0
    param = 2.0            # see the kind; omit for the default

Plant faults (``param``, units; what the plant does while it lasts):

============ =========================================================================
payload      m_L + param [1000 kg] (a load picked up / dropped: inertia and gravity)
slope        the ground slope becomes param [deg]
valve_stuck  the spool sticks at param (opening, -1..1; default: where it is)
pump_drop    supply pressure Ps - param [bar]
leakage      the motor's internal and external leakage x param (default 10)
relief_stuck the relief valves crack at param [bar] (default: never, stuck shut)
============ =========================================================================

Sensor faults: ``stuck`` (holds the value at the fault's start), ``bias`` (+param), ``noise``
(+ N(0, param), seeded), ``spike`` (+param for one sample); signals omega, p1, p2, Ps,
q1..q3 in their units (rad/s, bar, rad).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from hil.can import frames
from hil.faults.inject import KINDS as FRAME_KINDS
from hil.faults.inject import TIME_EPS_S, Fault, FaultError
from plant_emulator.params import PlantParams
from plant_emulator.sensors import SensorReading

if TYPE_CHECKING:
    from hil.can.codec import Codec
    from plant_emulator.plant import Plant
    from plant_emulator.scenario import Scenario

SENSOR_FAULTS = ("stuck", "bias", "noise", "spike")
#: sensor signal -> SensorReading field (q1..q3 index the link angles)
SENSOR_SIGNALS = ("omega", "p1", "p2", "Ps", "q1", "q2", "q3")
PLANT_FAULTS = ("payload", "slope", "valve_stuck", "pump_drop", "leakage", "relief_stuck")
ALL_KINDS = FRAME_KINDS + SENSOR_FAULTS + PLANT_FAULTS
_DEFAULT_LEAK_FACTOR = 10.0
_TABLE_KEYS = ("kind", "target", "start_s", "duration_s", "param")


def _check_time(kind: str, start_s: float, duration_s: float) -> None:
    for name, v in (("start_s", start_s), ("duration_s", duration_s)):
        if not (math.isfinite(v) and v >= 0.0):
            raise FaultError(f"fault {kind}: {name} must be a finite number >= 0, got {v!r}")


@dataclass(frozen=True)
class SensorFault:
    """A sensor that goes wrong while ``start_s <= t < start_s + duration_s`` (plant time):
    ``stuck`` (holds its value at the fault's start), ``bias`` (+``param``), ``noise``
    (+ N(0, ``param``), seeded), ``spike`` (+``param`` for one sample at the start). Units of
    the signal (rad/s, bar, rad)."""

    kind: str
    signal: str
    start_s: float
    duration_s: float
    param: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in SENSOR_FAULTS:
            raise FaultError(f"sensor fault {self.kind!r}: allowed {', '.join(SENSOR_FAULTS)}")
        if self.signal not in SENSOR_SIGNALS:
            raise FaultError(f"sensor fault {self.kind}: signal {self.signal!r}: allowed "
                             f"{', '.join(SENSOR_SIGNALS)}")
        _check_time(self.kind, self.start_s, self.duration_s)
        if not math.isfinite(self.param):
            raise FaultError(f"sensor fault {self.kind}: param must be a finite number")
        if self.kind == "noise" and self.param < 0.0:
            raise FaultError("sensor fault noise: param (the noise sigma) must be >= 0")


class SensorFaults:
    """A ``reading_filter`` for the emulator applying :class:`SensorFault` s."""

    def __init__(self, faults: Sequence[SensorFault], seed: int = 0) -> None:
        self.faults = tuple(faults)
        self._held: dict[int, float] = {}
        self._spiked: set[int] = set()
        self._rng = np.random.default_rng(seed)
        self.log: list[tuple[float, str, str | None, str]] = []
        self._was: list[bool] = [False] * len(self.faults)

    def __call__(self, r: SensorReading, t: float) -> SensorReading:
        for i, f in enumerate(self.faults):
            on = f.start_s - TIME_EPS_S <= t < f.start_s + f.duration_s - TIME_EPS_S
            if on != self._was[i]:
                self.log.append((t, f.kind, f.signal, "begin" if on else "end"))
                self._was[i] = on
            if not on:
                continue
            v = _get(r, f.signal)
            if f.kind == "stuck":
                v = self._held.setdefault(i, v)
            elif f.kind == "bias":
                v += f.param
            elif f.kind == "noise":
                v += f.param * float(self._rng.standard_normal())
            elif f.kind == "spike" and i not in self._spiked:
                self._spiked.add(i)
                v += f.param
            r = _set(r, f.signal, v)
        return r


def _get(r: SensorReading, name: str) -> float:
    if name.startswith("q"):
        return r.q[int(name[1]) - 1]
    return float(getattr(r, name))


def _set(r: SensorReading, name: str, v: float) -> SensorReading:
    if name.startswith("q"):
        q = list(r.q)
        q[int(name[1]) - 1] = v
        return replace(r, q=(q[0], q[1], q[2]))
    changes: dict[str, Any] = {name: v}
    return replace(r, **changes)


@dataclass(frozen=True)
class PlantFault:
    """A change of the true plant while ``start_s <= t < start_s + duration_s`` (module
    docstring for the kinds and ``param``)."""

    kind: str
    start_s: float
    duration_s: float
    param: float = math.nan

    def __post_init__(self) -> None:
        if self.kind not in PLANT_FAULTS:
            raise FaultError(f"plant fault {self.kind!r}: allowed {', '.join(PLANT_FAULTS)}")
        _check_time(self.kind, self.start_s, self.duration_s)
        p, k = self.param, self.kind
        need = {"payload": "the payload change [1000 kg]", "slope": "the slope [deg]",
                "pump_drop": "the supply pressure drop [bar]"}
        if k in need and not math.isfinite(p):
            raise FaultError(f"plant fault {k}: param ({need[k]}) is required, e.g. {k}@3+5=2")
        limits = {"payload": (-100.0, 100.0), "slope": (-45.0, 45.0),
                  "valve_stuck": (-1.0, 1.0), "pump_drop": (0.0, 1000.0),
                  "leakage": (0.0, 1e4), "relief_stuck": (0.0, 2000.0)}
        lo, hi = limits[k]
        if math.isfinite(p) and not lo <= p <= hi:
            raise FaultError(f"plant fault {k}: param {p:g} outside [{lo:g}, {hi:g}]")

    def active(self, t: float) -> bool:
        """As :meth:`hil.faults.inject.Fault.active` (edges 1 ns early)."""
        return self.start_s - TIME_EPS_S <= t < self.start_s + self.duration_s - TIME_EPS_S

    def apply(self, p: PlantParams) -> PlantParams:
        """The true parameters while this fault lasts (``p``: without it)."""
        k, v = self.kind, self.param
        if k == "payload":
            return dataclasses.replace(p, m_L=max(0.0, p.m_L + v))
        if k == "slope":
            return dataclasses.replace(p, alpha=math.radians(v))
        if k == "pump_drop":
            return dataclasses.replace(p, Ps=max(p.p_ref, p.Ps - v))
        if k == "leakage":
            f = _DEFAULT_LEAK_FACTOR if math.isnan(v) else v
            return dataclasses.replace(p, C_im=p.C_im * f, C_em1=p.C_em1 * f,
                                       C_em2=p.C_em2 * f)
        if k == "relief_stuck":
            return dataclasses.replace(p, p_relief=math.inf if math.isnan(v) else v)
        return p  # valve_stuck: the spool, not a parameter


class PlantFaults:
    """Applies :class:`PlantFault` s to a plant at period boundaries: ``step(plant, t)``
    recomputes the true parameters from the fault-free ones whenever a fault begins or
    ends (overlapping faults combine in their order)."""

    def __init__(self, faults: Sequence[PlantFault]) -> None:
        self.faults = tuple(faults)
        self._was = [False] * len(self.faults)
        self._base: PlantParams | None = None
        self.log: list[tuple[float, str, str | None, str]] = []

    def step(self, plant: Plant, t: float) -> None:
        changed = False
        for i, f in enumerate(self.faults):
            on = f.active(t)
            if on != self._was[i]:
                self.log.append((t, f.kind, None, "begin" if on else "end"))
                self._was[i] = on
                changed = True
        if not changed:
            return
        if self._base is None:
            self._base = plant.params
        p = self._base
        stuck: float | None = None
        for i, f in enumerate(self.faults):
            if self._was[i]:
                p = f.apply(p)
                if f.kind == "valve_stuck":
                    stuck = plant.state.x_v if math.isnan(f.param) else f.param
        plant.set_params(p, spool_stuck_at=stuck)


@dataclass(frozen=True)
class FaultPlan:
    """The faults of one run, by where they act."""

    frame: tuple[Fault, ...] = ()  #: frame and bus faults on the plant's frames
    sensor: tuple[SensorFault, ...] = ()
    plant: tuple[PlantFault, ...] = ()
    #: VALVE_CMD faults (the controller's side): the co-simulation's only
    controller: tuple[Fault, ...] = field(default=())

    def __bool__(self) -> bool:
        return bool(self.frame or self.sensor or self.plant or self.controller)

    def __add__(self, other: FaultPlan) -> FaultPlan:
        return FaultPlan(self.frame + other.frame, self.sensor + other.sensor,
                         self.plant + other.plant, self.controller + other.controller)

    @property
    def count(self) -> int:
        return len(self.frame) + len(self.sensor) + len(self.plant) + len(self.controller)


def make_fault(kind: str, target: str | None, start_s: float, duration_s: float,
               param: float = math.nan) -> FaultPlan:
    """One fault of any kind as a plan (``target``: message, signal or None)."""
    if kind in SENSOR_FAULTS:
        if not target:
            raise FaultError(f"sensor fault {kind}: name the signal ({', '.join(SENSOR_SIGNALS)}"
                             f"), e.g. {kind}:omega@2+0.2")
        return FaultPlan(sensor=(SensorFault(kind, target, start_s, duration_s,
                                             0.0 if math.isnan(param) else param),))
    if kind in PLANT_FAULTS:
        if target:
            raise FaultError(f"plant fault {kind}: takes no target, got {target!r}")
        return FaultPlan(plant=(PlantFault(kind, start_s, duration_s, param),))
    if kind in FRAME_KINDS:
        return FaultPlan(frame=(Fault(kind, start_s, duration_s, target or None, param),))
    raise FaultError(f"fault kind {kind!r}: allowed: {', '.join(ALL_KINDS)}")


def parse_fault_text(text: str) -> FaultPlan:
    """``KIND[:TARGET]@START+DURATION[=PARAM]`` (module docstring) as a plan."""
    head, at, rest = text.partition("@")
    when, _, param = rest.partition("=")
    start, plus, dur = when.partition("+")
    kind, _, target = head.partition(":")
    try:
        if not at or not plus:
            raise ValueError
        t0, d, prm = float(start), float(dur), float(param) if param else math.nan
    except ValueError:
        raise FaultError(f"fault {text!r}: expected KIND[:TARGET]@START+DURATION[=PARAM] "
                         "(seconds), e.g. drop:SWING_STATE@2+0.05 or payload@3+5=2") from None
    return make_fault(kind.strip(), target.strip() or None, t0, d, prm)


def plan_from_tables(tables: Sequence[Mapping[str, Any]], where: str) -> FaultPlan:
    """A scenario's ``[[faults]]`` tables (module docstring); errors name ``where`` and the
    table's index."""
    plan = FaultPlan()
    for n, t in enumerate(tables):
        at = f"{where}: faults[{n}]"
        if not isinstance(t, Mapping):
            raise FaultError(f"{at}: expected a table (kind, target, start_s, duration_s, "
                             "param)")
        extra = [k for k in t if k not in _TABLE_KEYS]
        if extra:
            raise FaultError(f"{at}: unknown key(s) {', '.join(map(str, extra))}; allowed: "
                             f"{', '.join(_TABLE_KEYS)}")
        for k in ("kind", "start_s", "duration_s"):
            if k not in t:
                raise FaultError(f"{at}: missing {k!r}")
        kind, target = t["kind"], t.get("target", "")
        if not isinstance(kind, str) or not isinstance(target, str):
            raise FaultError(f"{at}: kind and target must be strings")
        nums = []
        for k in ("start_s", "duration_s", "param"):
            v = t.get(k, math.nan)
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise FaultError(f"{at}: {k} must be a number, got {v!r}")
            nums.append(float(v))
        try:
            plan = plan + make_fault(kind, target or None, nums[0], nums[1], nums[2])
        except FaultError as exc:
            raise FaultError(f"{at}: {exc}") from None
    return plan


def fault_record(edge: tuple[float, str, str | None, str]) -> dict[str, Any]:
    """One fault edge as JSON (results' ``faults``, telemetry ``plant/faults``)."""
    t, kind, target, what = edge
    return {"t_s": t, "kind": kind, "target": target or "", "edge": what}


def windows_from_records(records: Sequence[Mapping[str, Any]]) -> list[tuple[float, float, str]]:
    """``(start_s, end_s, label)`` from fault edge records (an unmatched begin ends at inf)."""
    open_: dict[tuple[str, str], list[float]] = {}
    out: list[tuple[float, float, str]] = []
    for r in records:
        key = (str(r["kind"]), str(r.get("target", "")))
        if r["edge"] == "begin":
            open_.setdefault(key, []).append(float(r["t_s"]))
        elif open_.get(key):
            out.append((open_[key].pop(0), float(r["t_s"]), _label(*key)))
    out += [(t0, math.inf, _label(*k)) for k, ts in open_.items() for t0 in ts]
    return sorted(out)


def _label(kind: str, target: str) -> str:
    return kind + (f":{target}" if target else "")


def fault_windows(plan: FaultPlan) -> list[tuple[float, float, str]]:
    """``(start_s, end_s, label)`` of every fault (for plots and judges)."""
    out: list[tuple[float, float, str]] = []
    for f in (*plan.frame, *plan.controller):
        out.append((f.start_s, f.start_s + f.duration_s,
                    f.kind + (f":{f.message}" if f.message else "")))
    for s in plan.sensor:
        out.append((s.start_s, s.start_s + s.duration_s, f"{s.kind}:{s.signal}"))
    for p in plan.plant:
        out.append((p.start_s, p.start_s + p.duration_s, p.kind))
    return sorted(out)


def plant_side_plan(scenario: Scenario, texts: Sequence[str], codec: Codec | None = None
                    ) -> FaultPlan:
    """The faults the emulator injects: the scenario's ``[[faults]]`` and ``--fault`` texts,
    checked (kinds, targets against the DBC, times within the scenario)."""
    plan = plan_from_tables(scenario.faults, scenario.source or scenario.name)
    for text in texts:
        try:
            plan = plan + parse_fault_text(text)
        except FaultError as exc:
            raise FaultError(f"--fault: {exc}") from None
    if codec is not None:
        for f in plan.frame:
            if f.message is None:
                continue
            if f.message not in codec.db.specs:
                raise FaultError(f"fault {f.kind}: message {f.message!r} is not in the DBC "
                                 f"{codec.path}; known: {', '.join(codec.db.message_names)}")
            if f.message not in frames.INPUTS:
                raise FaultError(f"fault {f.kind}: {f.message} is sent by the controller; the "
                                 "emulator injects faults into the plant's frames only ("
                                 f"{', '.join(frames.INPUTS)})")
    for start, _end, label in fault_windows(plan):
        if start >= scenario.duration_s:
            raise FaultError(f"fault {label} starts at {start:g} s, after the scenario "
                             f"{scenario.name} ends ({scenario.duration_s:g} s)")
    return plan

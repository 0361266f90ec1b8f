"""The fault matrix: every fault on the paper scenario in the deterministic co-simulation
(:mod:`hil.harness.cosim`), each against what the fault policy (docs/spec/architecture.md)
says must happen, written down here by hand.

Each case injects one fault at ``T_FAULT`` (2 s, mid-swing) into paper-flat shortened to
``DURATION_S`` (the operator lever returns to neutral at 5 s, so a SAFE episode can recover
by the policy: inputs fresh for the hold time *and* the lever at neutral). A row says:

- ``expected``: ``"safe"`` (the service must go SAFE within ``budget_ms`` of the fault's
  start, then recover) or ``"ride"`` (not an input fault the controller can see: it must stay
  out of SAFE, keep |e_w| below ``e_w_bound`` and the chambers below the relief setting);
- ``detected``: it went SAFE after the fault started; ``time_to_safe_ms``; ``recovered``: it
  was ACTIVE at the end; ``max_abs_e_w`` [rad/s] and ``max_p_bar`` over the ACTIVE ticks from
  the fault's start on; ``lost_records``: ticks or truth rows missing from the files;
- ``reaction_ms`` (``"safe"`` rows): the measured fault reaction time, from the last fresh
  frame of the faulted input(s) (the newest valid one the service held when it reacted, at
  the latest the fault's start) to the first tick after the fault's start that sent a neutral
  VALVE_CMD or was SAFE; against ``reaction_bound_ms``, the bound the service computed for its
  configuration, and ``reaction_limit_ms``, the safety limit (hil/configs/safety.toml);
- ``dtcs``: the DTCs the fault memory reported active (hil/diag: the feed of a running
  service, stepped with each tick here) from the fault's start on, against
  ``expected_dtcs``, those the DTC table (docs/spec/diagnostics.md) says the fault causes;
- ``ok``: every expectation of the row holds (a ``"safe"`` row also fails when its reaction
  time exceeds the bound or the limit; any row when an expected DTC was not reported).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from controller.params import ControllerParams, load_controller_params
from hil.can import frames
from hil.common.safety import safety_limits
from hil.diag.dtc import dtc_by_key
from hil.diag.feed import FaultFeed, FeedSettings
from hil.diag.memory import FaultMemory
from hil.faults.inject import Fault
from hil.faults.plan import FaultPlan, PlantFault, SensorFault
from hil.harness.cosim import CosimResult, first_state_after, run_cosim
from hil.service.service import ControllerService, State, TickRecord
from plant_emulator.scenario import Scenario, ScenarioError, load_scenario, scenario_from_dict
from purekit.tomlfile import read_toml

T_FAULT = 2.0  #: when every fault starts [s]
DURATION_S = 6.0  #: the shortened paper-flat scenario [s]
RELIEF_BAR = 250.0


@dataclass(frozen=True)
class Case:
    """One fault and its written-down expectation."""

    name: str
    expected: str  #: "safe" or "ride"
    plant_faults: tuple[Fault, ...] = ()
    controller_faults: tuple[Fault, ...] = ()
    sensor_faults: tuple[SensorFault, ...] = ()
    changes: tuple[PlantFault, ...] = ()  #: plant faults
    budget_ms: float = 15.0  #: "safe": SAFE within this long of the fault's start (3 cycles)
    e_w_bound: float = 0.05  #: "ride": |e_w| stays below this [rad/s]
    relief_ok: bool = False  #: "ride": the relief may open (a valve that closes at speed)
    reason: str = ""  #: "safe": the SAFE event's reason (and CTRL_STATUS) must name this
    plant_hook: Callable[[Any, float], None] | None = None
    note: str = ""
    dtcs: tuple[str, ...] = ()  #: the DTCs (table keys) the fault must make active


def _f(kind: str, message: str | None, dur: float = 0.1, param: float = math.nan) -> Fault:
    return Fault(kind, T_FAULT, dur, message, param)


def _p(kind: str, dur: float, param: float = math.nan) -> tuple[PlantFault, ...]:
    return (PlantFault(kind, T_FAULT, dur, param),)


#: the matrix (docs/faults.md explains each expectation)
CASES: tuple[Case, ...] = (
    Case("drop SWING_STATE 100 ms", "safe", (_f("drop", "SWING_STATE"),),
         reason="SWING_STATE stale", dtcs=("swing_state_stale",)),
    Case("delay SWING_STATE 30 ms", "safe", (_f("delay", "SWING_STATE", 0.5, 30.0),),
         reason="SWING_STATE stale", dtcs=("swing_state_stale",)),
    Case("duplicate MOTOR_PRESSURES", "ride", (_f("duplicate", "MOTOR_PRESSURES", 0.5),),
         note="the copies are counter repeats: rejected, the originals arrive",
         dtcs=("counter_reject",)),
    Case("corrupt LINK_ANGLES (CRC)", "safe", (_f("corrupt", "LINK_ANGLES", param=5),),
         reason="LINK_ANGLES stale", dtcs=("crc_reject", "link_angles_stale")),
    Case("freeze counter SWING_STATE", "safe", (_f("freeze_counter", "SWING_STATE"),),
         reason="SWING_STATE stale", dtcs=("counter_reject", "swing_state_stale")),
    Case("jump counter MOTOR_PRESSURES", "ride", (_f("jump_counter", "MOTOR_PRESSURES"),),
         note="one frame rejected as a jump, then in sequence again: never stale",
         dtcs=("counter_reject",)),
    Case("out of range MOTOR_PRESSURES", "safe", (_f("out_of_range", "MOTOR_PRESSURES", 0.05),),
         budget_ms=5.0, reason="MOTOR_PRESSURES out of range",
         dtcs=("range_reject", "motor_pressures_invalid")),
    Case("wrong length SWING_STATE", "safe", (_f("wrong_length", "SWING_STATE"),),
         reason="SWING_STATE stale", dtcs=("length_reject", "swing_state_stale")),
    Case("drop OPERATOR_CMD 200 ms", "safe", (_f("drop", "OPERATOR_CMD", 0.2),),
         budget_ms=80.0, reason="OPERATOR_CMD stale", dtcs=("operator_cmd_stale",),
         note="its cycle is 20 ms: stale after 60 ms (3 of its cycles)"),
    Case("silent bus 100 ms (plant side)", "safe", (_f("silent", None),), reason="stale",
         dtcs=("swing_state_stale", "motor_pressures_stale", "link_angles_stale")),
    Case("flood 50 % (plant side)", "ride", (_f("flood", None, 1.0, 0.5),),
         note="foreign frames, filtered by the controller's receive filters"),
    Case("drop VALVE_CMD 100 ms", "ride", controller_faults=(_f("drop", "VALVE_CMD"),),
         relief_ok=True, e_w_bound=0.2,
         note="an output fault the controller cannot see: the valve driver's watchdog "
              "springs the valve to neutral after 20 ms; the swing brakes"),
    Case("delay VALVE_CMD 8 ms", "ride", controller_faults=(_f("delay", "VALVE_CMD", 1.0, 8.0),),
         e_w_bound=0.05),
    Case("spike omega +2.5 rad/s", "safe",
         sensor_faults=(SensorFault("spike", "omega", T_FAULT, 0.1, 2.5),), budget_ms=5.0,
         reason="SWING_STATE out of range or implausible", dtcs=("swing_state_invalid",),
         note="beyond the plausibility limit (2 rad/s): invalid at once"),
    Case("stuck omega 200 ms", "ride",
         sensor_faults=(SensorFault("stuck", "omega", T_FAULT, 0.2),), e_w_bound=0.15,
         relief_ok=True,
         note="valid frames with a frozen value are not detectable by the frame-level "
              "policy; the controller pushes against a reading that does not move, the "
              "pressure reaches the relief until the reading moves again"),
    Case("bias p1 +5 bar 1 s", "ride",
         sensor_faults=(SensorFault("bias", "p1", T_FAULT, 1.0, 5.0),), e_w_bound=0.01),
    Case("noise omega 2e-3 rad/s 1 s", "ride",
         sensor_faults=(SensorFault("noise", "omega", T_FAULT, 1.0, 2e-3),), e_w_bound=0.02),
    # plant faults: not input faults; the controller keeps tracking within the stated bound
    Case("payload +2 t (3 -> 5 t) 3 s", "ride", changes=_p("payload", 3.0, 2.0),
         e_w_bound=0.01, note="the adaptation and the robust term absorb the inertia step"),
    Case("payload -2 t (3 -> 1 t) 3 s", "ride", changes=_p("payload", 3.0, -2.0),
         e_w_bound=0.01),
    Case("slope 0 -> 10 deg 3 s", "ride", changes=_p("slope", 3.0, 10.0), e_w_bound=0.03,
         note="the gravity moment the controller's model does not have until it adapts"),
    Case("valve stuck 200 ms", "ride", changes=_p("valve_stuck", 0.2), e_w_bound=0.05,
         relief_ok=True, note="the spool holds its opening; when it frees, the pressure "
         "built against it opens the relief for a moment"),
    Case("pump drop 100 bar 1 s", "ride", changes=_p("pump_drop", 1.0, 100.0),
         e_w_bound=0.01),
    Case("leakage x10 1 s", "ride", changes=_p("leakage", 1.0, 10.0), e_w_bound=0.01),
    Case("relief stuck shut 3.5 s", "ride", changes=_p("relief_stuck", 3.5), e_w_bound=0.01,
         note="through the stop at 5 s: the command limits keep the chambers below the "
              "relief setting without the relief"),
    Case("relief cracking at 150 bar 1 s", "ride", changes=_p("relief_stuck", 1.0, 150.0),
         e_w_bound=0.01, relief_ok=True),
)


class ReactionProbe:
    """Watches a co-simulated service from ``T_FAULT`` on: the first tick that sent a neutral
    VALVE_CMD or was not ACTIVE, and the last fresh frame of the inputs it flagged (module
    docstring, ``reaction_ms``)."""

    def __init__(self) -> None:
        self.service: ControllerService | None = None
        self.reaction_s: float | None = None

    def on_service(self, service: ControllerService) -> None:
        self.service = service

    def on_tick(self, rec: TickRecord) -> None:
        svc = self.service
        if self.reaction_s is not None or svc is None or rec.t_mono < T_FAULT - 1e-9:
            return
        if rec.command is not None and rec.state is State.ACTIVE:
            return  # still commanding: no reaction yet
        flagged = [n for n in frames.INPUTS
                   if rec.faults & (frames.fault_bit(n, "stale") | frames.fault_bit(n, "invalid"))]
        fresh = [svc.inputs.latest[n].t_rx for n in flagged if n in svc.inputs.latest]
        last_fresh = min([T_FAULT, *fresh])
        self.reaction_s = rec.t_mono - last_fresh


class DtcProbe:
    """The fault memory of a co-simulated service, fed as a running service feeds it
    (:class:`~hil.diag.feed.FaultFeed`), its pass run after every tick on the virtual clock:
    the DTCs active from ``T_FAULT`` on."""

    def __init__(self) -> None:
        self.feed: FaultFeed | None = None
        self.seen: set[str] = set()

    def on_service(self, service: ControllerService) -> None:
        memory = FaultMemory(None)
        self.feed = FaultFeed(service, memory, settings=FeedSettings(),
                              clock=service.clock.now, monotonic=service.clock.now)
        memory.new_operation_cycle()

    def on_tick(self, rec: TickRecord) -> None:
        feed = self.feed
        if feed is None:
            return
        feed.on_tick(rec)
        feed.step()
        if rec.t_mono >= T_FAULT - 1e-9:
            self.seen.update(r.defn.key for r in feed.memory.active())


def dtc_text(key: str) -> str:
    """``key SPN/FMI (UDS 0xXXXXXX)`` of a table DTC."""
    d = dtc_by_key()[key]
    return f"{key} {d.spn}/{d.fmi} (0x{d.uds_dtc:06X})"


@dataclass
class Row:
    """One line of the matrix (the keys of matrix.json)."""

    fault: str
    expected: str
    detected: bool
    time_to_safe_ms: float | None
    max_abs_e_w: float
    max_p_bar: float
    recovered: bool
    lost_records: int
    ok: bool
    why: list[str] = field(default_factory=list)
    reason: str = ""  #: the reason the service gave for going SAFE
    fault_bits: int = 0  #: CTRL_STATUS fault bits with that transition
    #: "safe" rows: last fresh input frame -> first neutral VALVE_CMD / SAFE [ms] (measured)
    reaction_ms: float | None = None
    reaction_bound_ms: float = math.nan  #: the service's computed bound for its config [ms]
    reaction_limit_ms: float = math.nan  #: the safety limit (hil/configs/safety.toml) [ms]
    expected_dtcs: list[str] = field(default_factory=list)  #: the table's DTCs of the fault
    dtcs: list[str] = field(default_factory=list)  #: the DTCs reported active (keys)

    def as_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in ("fault", "expected", "detected",
                                              "time_to_safe_ms", "reaction_ms",
                                              "reaction_bound_ms", "reaction_limit_ms",
                                              "max_abs_e_w", "max_p_bar",
                                              "recovered", "lost_records", "ok", "why",
                                              "reason", "fault_bits")} | {
            "expected_dtcs": [_dtc_dict(k) for k in self.expected_dtcs],
            "dtcs": [_dtc_dict(k) for k in self.dtcs]}


def _dtc_dict(key: str) -> dict[str, Any]:
    d = dtc_by_key()[key]
    return {"key": key, "spn": d.spn, "fmi": d.fmi, "uds_dtc": f"0x{d.uds_dtc:06X}"}


def scenario() -> Scenario:
    """paper-flat shortened to DURATION_S."""
    base = load_scenario("paper-flat")
    data = read_toml(Path(base.source), ScenarioError)
    data["duration_s"] = DURATION_S
    data["name"] = f"paper-flat-{DURATION_S:g}s"
    return scenario_from_dict(data, where=f"fault matrix ({base.source})")


def judge(case: Case, res: CosimResult, reaction_s: float | None = None,
          dtcs: set[str] | None = None) -> Row:
    """The row of ``case`` from its run (the expectation is the case's, not the run's);
    ``reaction_s``: the measured reaction time of the run (:class:`ReactionProbe`);
    ``dtcs``: the DTCs reported active from the fault on (:class:`DtcProbe`; None: not
    watched, not judged)."""
    cols = res.run.columns
    t = cols["t"]
    after = t >= T_FAULT - 1e-9
    e = np.abs(cols["e_w"][after])
    e_max = float(np.nanmax(e)) if np.isfinite(e).any() else math.nan
    p_max = float(np.nanmax(np.maximum(cols["p1"][after], cols["p2"][after])))
    t_safe = first_state_after(res, T_FAULT, "SAFE")
    detected = t_safe == t_safe
    ev = next((f for t_, k, f in res.events if k == "state" and f.get("new") == "SAFE"
               and t_ >= T_FAULT - 1e-9), {})
    reason, bits = str(ev.get("reason", "")), int(ev.get("faults", 0))
    tts = max((t_safe - T_FAULT) * 1e3, 0.0) if detected else None
    recovered = res.service.state.name == "ACTIVE"
    reaction_ms = (reaction_s * 1e3 if case.expected == "safe" and reaction_s is not None
                   else None)
    bound_ms = res.service.fault_reaction.bound_s * 1e3
    limit_ms = safety_limits().fault_reaction_max_ms
    why: list[str] = []
    if case.expected == "safe":
        if not detected:
            why.append("did not go SAFE")
        elif tts is not None and tts > case.budget_ms + 1e-6:
            why.append(f"SAFE after {tts:.0f} ms > {case.budget_ms:g} ms")
        if not recovered:
            why.append("not ACTIVE again by the end")
        if detected and case.reason not in reason:
            why.append(f"reason {reason!r} does not name {case.reason!r}")
        if detected and not bits:
            why.append("no fault bit in CTRL_STATUS")
        if reaction_ms is None:
            why.append("no reaction measured")
        else:
            if reaction_ms > bound_ms + 1e-6:
                why.append(f"reaction {reaction_ms:.1f} ms > the configuration's bound "
                           f"{bound_ms:.1f} ms")
            if reaction_ms > limit_ms + 1e-6:
                why.append(f"reaction {reaction_ms:.1f} ms > the {limit_ms:g} ms limit")
    else:
        if detected:
            why.append("went SAFE")
        if not e_max <= case.e_w_bound:
            why.append(f"|e_w| {e_max:.3g} > {case.e_w_bound:g} rad/s")
        if not case.relief_ok and p_max >= RELIEF_BAR:
            why.append(f"relief reached ({p_max:.0f} bar)")
    if res.lost_records:
        why.append(f"{res.lost_records} records lost")
    seen = sorted(dtcs or ())
    if dtcs is not None:
        why.extend(f"DTC {dtc_text(k)} not reported" for k in case.dtcs if k not in dtcs)
    return Row(case.name, case.expected, detected, tts, e_max, p_max, recovered,
               res.lost_records, not why, why, reason, bits, reaction_ms, bound_ms, limit_ms,
               list(case.dtcs), seen)


def run_matrix(cases: Sequence[Case] = CASES, params: ControllerParams | None = None,
               out_dir: Path | None = None,
               progress: Callable[[int, int, str], None] | None = None) -> list[Row]:
    """Run every case (in a fresh co-simulation each) and judge it."""
    p = params or load_controller_params()
    sc = scenario()
    rows = []
    for i, case in enumerate(cases):
        if progress is not None:
            progress(i, len(cases), case.name)
        folder = None if out_dir is None else out_dir / f"{i:02d}"
        probe, dtc = ReactionProbe(), DtcProbe()

        def on_tick(rec: TickRecord, probe: ReactionProbe = probe, dtc: DtcProbe = dtc
                    ) -> None:
            probe.on_tick(rec)
            dtc.on_tick(rec)

        def on_service(svc: ControllerService, probe: ReactionProbe = probe,
                       dtc: DtcProbe = dtc) -> None:
            probe.on_service(svc)
            dtc.on_service(svc)

        res = run_cosim(sc, p, plant_faults=case.plant_faults,
                        controller_faults=case.controller_faults,
                        sensor_faults=case.sensor_faults, out_dir=folder,
                        plant_hook=case.plant_hook, plan=FaultPlan(plant=case.changes),
                        on_tick=on_tick, on_service=on_service)
        rows.append(judge(case, res, probe.reaction_s, dtc.seen))
    return rows


def markdown(rows: Sequence[Row]) -> str:
    """matrix.md: one line per fault."""
    out = ["| fault | expected | detected | time to SAFE [ms] | reaction [ms] (bound, limit) "
           "| max abs e_w [rad/s] | max p [bar] | recovered | lost records "
           "| DTC expected: key SPN/FMI (UDS) | DTCs reported | ok |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        tts = "-" if r.time_to_safe_ms is None else f"{r.time_to_safe_ms:.0f}"
        react = "-" if r.reaction_ms is None else (
            f"{r.reaction_ms:.1f} ({r.reaction_bound_ms:.1f}, {r.reaction_limit_ms:g})")
        ok = "yes" if r.ok else "NO: " + "; ".join(r.why)
        want = ", ".join(dtc_text(k) for k in r.expected_dtcs) or "-"
        seen = ", ".join(r.dtcs) or "-"
        out.append(f"| {r.fault} | {r.expected} | {'yes' if r.detected else 'no'} | {tts} | "
                   f"{react} | {r.max_abs_e_w:.3g} | {r.max_p_bar:.0f} | "
                   f"{'yes' if r.recovered else 'no'} | {r.lost_records} | {want} | {seen} "
                   f"| {ok} |")
    return "\n".join(out) + "\n"

"""The fault matrix written with the swing_hil plugin (docs/testing.md): every fault of
``hil faults`` injected at 2 s into paper-flat cut to 6 s (the lever back at neutral at 5 s,
so a SAFE episode can recover), in lockstep on the co-simulation's own bus, each row's
expectation written down *here*, by hand, from the fault policy (docs/spec/architecture.md,
"Fault policy"; docs/faults.md; the DTC table of docs/spec/diagnostics.md), not taken from
the matrix module (hil/harness/faultmatrix.py) or from a run.

One rig run per fault (``rig_factory``), shared by the tests that look at it: for a
"safe" row, that it goes SAFE in time with the reason and the CTRL_STATUS bit, and recovers;
its measured reaction time against the bound; for a "ride" row, that it stays ACTIVE with
|e_w| and the chamber pressures bounded; for every row, the DTCs the fault memory reports."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import pytest

from hil.testing.rig import Rig

T_FAULT = 2.0  #: when every fault starts [s]
END_S = 6.0  #: the shortened paper-flat [s]
DT_S = 0.005  #: the control period (200 Hz) [s]

#: every test of the file: the matrix's scenario, in lockstep on the in-process bus
pytestmark = pytest.mark.hil(scenario="paper-flat", params="arc-n", duration_s=END_S,
                             interface="memory")

CYCLE_MS = 5.0  #: SWING_STATE / MOTOR_PRESSURES / LINK_ANGLES cycle
OPERATOR_CYCLE_MS = 20.0
REACTION_LIMIT_MS = 250.0  #: hil/configs/safety.toml
#: the shipped policy's bound: 3 x the slowest input's (OPERATOR_CMD) cycle + one period + the
#: phase lock's largest deadline move (offset 0.5 ms + wait 2 ms) and its 2 ms wait
REACTION_BOUND_MS = 3 * OPERATOR_CYCLE_MS + CYCLE_MS + (0.5 + 2.0) + 2.0
#: the measured reaction (last fresh frame -> neutral VALVE_CMD) in lockstep, where ticks come
#: exactly one period apart: a stale input is seen at the first tick after its limit (3
#: cycles + at most one period), an invalid value at the next tick (one period)
STALE_REACTION_MS = 3 * CYCLE_MS + CYCLE_MS
INVALID_REACTION_MS = CYCLE_MS
#: the relief valve's setting (plant_emulator/machine.toml): a chamber at it opens the relief
RELIEF_BAR = 250.0


@dataclass(frozen=True)
class Safe:
    """An input fault the controller sees: SAFE within ``within_ms`` of the fault's start,
    the change's reason naming ``reason``, CTRL_STATUS's ``status_bits`` set, ACTIVE again
    after the fault and the lever at neutral; the reaction within ``reaction_ms``."""

    fault: str  #: rig.inject's KIND[:TARGET]
    duration_s: float
    within_ms: float
    reason: str
    status_bits: tuple[str, ...]
    reaction_ms: float
    dtcs: frozenset[str]  #: the DTC table's keys the fault must make active
    param: float | None = None


@dataclass(frozen=True)
class Ride:
    """A fault the controller cannot see as an input fault: ACTIVE throughout, |e_w| <=
    ``e_w_max`` [rad/s], the chambers below the relief setting unless ``relief_ok``."""

    fault: str
    duration_s: float
    e_w_max: float
    dtcs: frozenset[str] = frozenset()
    relief_ok: bool = False
    no_dtc: bool = False  #: nothing the controller can see: no DTC at all
    param: float | None = None


def _keys(*k: str) -> frozenset[str]:
    return frozenset(k)


#: the rows (names as ``hil faults`` names them). DTCs: a stale or invalid input its own; a
#: frame the receiver rejects its reject class too; what the controller cannot see (an output
#: fault, a plant fault, a valid but wrong reading, foreign frames) none. More may be
#: reported (a delayed frame also jumps the counter; a silent bus also starves OPERATOR_CMD).
ROWS: dict[str, Safe | Ride] = {
    "drop SWING_STATE 100 ms": Safe(
        "drop:SWING_STATE", 0.1, 3 * CYCLE_MS, "SWING_STATE", ("flt_swing_state_stale",),
        STALE_REACTION_MS, _keys("swing_state_stale")),
    "delay SWING_STATE 30 ms": Safe(
        "delay:SWING_STATE", 0.5, 3 * CYCLE_MS, "SWING_STATE", ("flt_swing_state_stale",),
        STALE_REACTION_MS, _keys("swing_state_stale"), param=30.0),
    "duplicate MOTOR_PRESSURES": Ride(
        "duplicate:MOTOR_PRESSURES", 0.5, 0.005, _keys("counter_reject")),
    "corrupt LINK_ANGLES (CRC)": Safe(
        "corrupt:LINK_ANGLES", 0.1, 3 * CYCLE_MS, "LINK_ANGLES", ("flt_link_angles_stale",),
        STALE_REACTION_MS, _keys("crc_reject", "link_angles_stale"), param=5.0),
    "freeze counter SWING_STATE": Safe(
        "freeze_counter:SWING_STATE", 0.1, 3 * CYCLE_MS, "SWING_STATE",
        ("flt_swing_state_stale",), STALE_REACTION_MS,
        _keys("counter_reject", "swing_state_stale")),
    "jump counter MOTOR_PRESSURES": Ride(
        "jump_counter:MOTOR_PRESSURES", 0.1, 0.005, _keys("counter_reject")),
    "out of range MOTOR_PRESSURES": Safe(
        "out_of_range:MOTOR_PRESSURES", 0.05, CYCLE_MS, "MOTOR_PRESSURES",
        ("flt_motor_pressures_invalid",), INVALID_REACTION_MS,
        _keys("range_reject", "motor_pressures_invalid")),
    "wrong length SWING_STATE": Safe(
        "wrong_length:SWING_STATE", 0.1, 3 * CYCLE_MS, "SWING_STATE",
        ("flt_swing_state_stale",), STALE_REACTION_MS,
        _keys("length_reject", "swing_state_stale")),
    # its cycle is 20 ms: stale after 60 ms (3 of its cycles)
    "drop OPERATOR_CMD 200 ms": Safe(
        "drop:OPERATOR_CMD", 0.2, 4 * OPERATOR_CYCLE_MS, "OPERATOR_CMD",
        ("flt_operator_cmd_stale",), 3 * OPERATOR_CYCLE_MS + CYCLE_MS,
        _keys("operator_cmd_stale")),
    "silent bus 100 ms (plant side)": Safe(
        "silent", 0.1, 3 * CYCLE_MS, "stale",
        ("flt_swing_state_stale", "flt_motor_pressures_stale", "flt_link_angles_stale"),
        STALE_REACTION_MS,
        _keys("swing_state_stale", "motor_pressures_stale", "link_angles_stale")),
    # foreign frames, filtered by the controller's receive filters
    "flood 50 % (plant side)": Ride("flood", 1.0, 0.005, no_dtc=True, param=0.5),
    # an output fault the controller cannot see: the valve driver's watchdog springs the
    # valve to neutral after 20 ms; the swing brakes, the relief may open
    "drop VALVE_CMD 100 ms": Ride("drop:VALVE_CMD", 0.1, 0.2, relief_ok=True, no_dtc=True),
    "delay VALVE_CMD 8 ms": Ride("delay:VALVE_CMD", 1.0, 0.005, param=8.0),
    # beyond the plausibility limit (2 rad/s): invalid at once
    "spike omega +2.5 rad/s": Safe(
        "spike:omega", 0.1, CYCLE_MS, "SWING_STATE", ("flt_swing_state_invalid",),
        INVALID_REACTION_MS, _keys("swing_state_invalid"), param=2.5),
    # a valid frame with a frozen value is not detectable by the frame-level policy: the
    # controller pushes against a reading that does not move, the pressure reaches the relief
    "stuck omega 200 ms": Ride("stuck:omega", 0.2, 0.15, relief_ok=True, no_dtc=True),
    "bias p1 +5 bar 1 s": Ride("bias:p1", 1.0, 0.005, param=5.0),
    "noise omega 2e-3 rad/s 1 s": Ride("noise:omega", 1.0, 0.02, param=2e-3),
    # plant faults are not input faults: keep tracking within these bounds, never SAFE
    "payload +2 t (3 -> 5 t) 3 s": Ride("payload", 3.0, 0.01, no_dtc=True, param=2.0),
    "payload -2 t (3 -> 1 t) 3 s": Ride("payload", 3.0, 0.01, no_dtc=True, param=-2.0),
    "slope 0 -> 10 deg 3 s": Ride("slope", 3.0, 0.03, no_dtc=True, param=10.0),
    # the spool holds its opening; when it frees, the pressure built against it opens the
    # relief for a moment
    "valve stuck 200 ms": Ride("valve_stuck", 0.2, 0.05, relief_ok=True, no_dtc=True),
    "pump drop 100 bar 1 s": Ride("pump_drop", 1.0, 0.01, no_dtc=True, param=100.0),
    "leakage x10 1 s": Ride("leakage", 1.0, 0.01, no_dtc=True, param=10.0),
    # through the stop at 5 s: the command limits keep the chambers below the relief
    # setting without the relief
    "relief stuck shut 3.5 s": Ride("relief_stuck", 3.5, 0.01, no_dtc=True),
    "relief cracking at 150 bar 1 s": Ride("relief_stuck", 1.0, 0.01, relief_ok=True,
                                           no_dtc=True, param=150.0),
}
SAFE_ROWS = sorted(n for n, r in ROWS.items() if isinstance(r, Safe))
RIDE_ROWS = sorted(n for n, r in ROWS.items() if isinstance(r, Ride))
#: the rows the clean run is compared with (one xdist group: their runs are made once)
COMPARED = ("drop VALVE_CMD 100 ms", "stuck omega 200 ms")


def _rows(names: list[str]) -> list[Any]:
    """``names`` as parameters, each row's tests in one pytest-xdist group (with ``--dist
    loadgroup`` they run on one worker, which makes the row's rig once)."""
    return [pytest.param(n, marks=pytest.mark.xdist_group(
        "faultmatrix-compared" if n in COMPARED else f"faultmatrix-{n}")) for n in names]


@pytest.fixture(scope="module")
def runs() -> dict[str, Rig]:
    """The rigs run so far in this module (one per fault)."""
    return {}


@pytest.fixture
def faulted(request: pytest.FixtureRequest, rig_factory: Any, runs: dict[str, Rig]) -> Rig:
    """The run of the test's row (the parameter ``name``), made at its first test."""
    name = request.node.callspec.params["name"]
    if name not in runs:
        row = ROWS[name]
        rig = rig_factory()
        rig.inject(row.fault, at=T_FAULT, duration=row.duration_s, param=row.param)
        rig.run()
        runs[name] = rig
    return runs[name]


def _complete(rig: Rig) -> None:
    """The whole run, every control period in the series (nothing lost)."""
    assert rig.observed is not None and rig.observed.complete
    assert len(rig.signal("t")) == round(END_S / DT_S) + 1


@pytest.mark.parametrize("name", _rows(SAFE_ROWS))
def test_safe_row_goes_safe_and_recovers(faulted: Rig, name: str) -> None:
    """SAFE within the row's time with its reason in the state change and in CTRL_STATUS,
    ACTIVE until the fault, ACTIVE again after it (and the lever at neutral) to the end."""
    row = ROWS[name]
    assert isinstance(row, Safe)
    faulted.expect_state("ACTIVE", throughout=(0.1, T_FAULT - DT_S))
    t_safe = faulted.expect_state("SAFE", after=T_FAULT, within_s=row.within_ms * 1e-3,
                                  reason=row.reason, then="ACTIVE")
    status = next(s for s in faulted.ctrl_status if s["t"] >= t_safe and s["state"] == 2)
    for bit in row.status_bits:
        assert status[bit] == 1, (bit, status)
    _complete(faulted)


@pytest.mark.parametrize("name", _rows(SAFE_ROWS))
def test_safe_row_reaction_time(faulted: Rig, name: str) -> None:
    """The measured reaction (last fresh frame -> neutral VALVE_CMD) within the row's time,
    the bound the service computed for the shipped configuration and the safety limit."""
    row = ROWS[name]
    assert isinstance(row, Safe)
    reaction_s = faulted.expect_reaction(after=T_FAULT, within_ms=row.reaction_ms)
    assert reaction_s > 0.0
    r = faulted.reaction_time(after=T_FAULT)
    assert r is not None and r["bound_s"] * 1e3 == pytest.approx(REACTION_BOUND_MS)
    assert r["limit_s"] * 1e3 == pytest.approx(REACTION_LIMIT_MS)


@pytest.mark.parametrize("name", _rows(RIDE_ROWS))
def test_ride_row_rides_through(faulted: Rig, name: str) -> None:
    """ACTIVE at every tick, |e_w| within the row's bound from the fault on, the chambers
    below the relief setting (unless the row lets the relief open)."""
    row = ROWS[name]
    assert isinstance(row, Ride)
    faulted.expect_state("ACTIVE", throughout=(0.1, END_S))
    faulted.expect_signal("e_w", abs_max=row.e_w_max, between=(T_FAULT, END_S))
    if not row.relief_ok:  # below the setting: at it the relief opens
        for p in ("p1", "p2"):
            faulted.expect_signal(p, max=math.nextafter(RELIEF_BAR, 0.0),
                                  between=(T_FAULT, END_S))
    _complete(faulted)


@pytest.mark.parametrize("name", _rows(sorted(ROWS)))
def test_row_reports_the_dtcs_of_the_table(faulted: Rig, name: str) -> None:
    """The fault memory fed from the running service reports the fault's DTCs from the
    fault on (and a fault the controller cannot see reports none)."""
    row = ROWS[name]
    for key in sorted(row.dtcs):
        faulted.expect_dtc(key, after=T_FAULT)
    if isinstance(row, Ride) and row.no_dtc:
        faulted.expect_no_dtc(after=T_FAULT)


@pytest.mark.xdist_group("faultmatrix-compared")
def test_a_clean_run_tracks_and_the_faults_change_it(rig_factory: Any,
                                                     runs: dict[str, Rig]) -> None:
    """The rows see the faults: a fault-free run of the same scenario tracks far inside a
    ride bound, and the worst faulted rides are more than ten times worse (so the bounds can
    fail)."""
    clean = rig_factory()
    clean.expect_state("ACTIVE", throughout=(0.1, END_S))
    clean.expect_signal("e_w", abs_max=math.nextafter(0.005, 0.0))  # < 5e-3
    clean.expect_no_dtc()
    e = clean.signal("e_w")
    e_clean = max(abs(x) for x in e if math.isfinite(x))
    for name in COMPARED:
        if name not in runs:
            row = ROWS[name]
            rig = rig_factory()
            rig.inject(row.fault, at=T_FAULT, duration=row.duration_s, param=row.param)
            runs[name] = rig
        e_f = runs[name].signal("e_w")
        assert max(abs(x) for x in e_f if math.isfinite(x)) > 10 * e_clean, name


def test_every_fault_of_the_matrix_has_a_row() -> None:
    """Every case of ``hil faults`` has a row here (and nothing unexpected), every frame,
    bus, sensor and plant fault kind is in one."""
    from hil.harness.faultmatrix import CASES

    assert {c.name for c in CASES} == set(ROWS)
    text = " ".join(ROWS)
    for word in ("drop", "delay", "duplicate", "corrupt", "freeze counter", "jump counter",
                 "out of range", "wrong length", "silent", "flood", "stuck", "bias", "noise",
                 "spike", "payload", "slope", "valve stuck", "pump drop", "leakage",
                 "relief stuck"):
        assert word in text, word


@pytest.mark.parametrize("name", sorted(ROWS))
def test_hil_faults_states_the_same_expectation(name: str) -> None:
    """``hil faults`` (hil/harness/faultmatrix.py) judges each row by the expectation written
    here: the same kind, time to SAFE, reason, relief and DTCs, and the same fault (its
    kind, target, start, length and parameter)."""
    from hil.faults.plan import FaultPlan, parse_fault_text
    from hil.harness.faultmatrix import CASES
    from hil.harness.faultmatrix import T_FAULT as MATRIX_T_FAULT

    case = next(c for c in CASES if c.name == name)
    row = ROWS[name]
    assert MATRIX_T_FAULT == T_FAULT
    assert set(case.dtcs) == set(row.dtcs)
    if isinstance(row, Safe):
        assert case.expected == "safe"
        assert case.budget_ms == pytest.approx(row.within_ms)
        assert row.reason in case.reason
    else:
        assert case.expected == "ride"  # (its |e_w| bounds are looser than the rows here)
        assert case.relief_ok == row.relief_ok
    text = f"{row.fault}@{T_FAULT!r}+{row.duration_s!r}"
    if row.param is not None:
        text += f"={row.param!r}"
    ours = parse_fault_text(text)
    theirs = FaultPlan(frame=(*case.plant_faults, *case.controller_faults),
                       sensor=case.sensor_faults, plant=case.changes)
    for a, b in ((ours.frame, theirs.frame), (ours.sensor, theirs.sensor),
                 (ours.plant, theirs.plant)):
        assert [_fields(f) for f in a] == [_fields(f) for f in b]


def _fields(fault: Any) -> tuple[Any, ...]:
    """A fault's fields, NaN as None (NaN != NaN)."""
    import dataclasses

    return tuple(None if isinstance(v, float) and math.isnan(v) else v
                 for v in dataclasses.astuple(fault))

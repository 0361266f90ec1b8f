"""Assertions on a rig's run that read like a specification and, when they fail, say where:
the time and the value of the first sample that broke the bound, the worst one, and what the
service said (the reason of a state change). Each raises :class:`HilAssertionError` (an
``AssertionError``: pytest shows its message as the failure) and records what it looked at
in ``rig.checks`` for the report's figure (hil/testing/report.py)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hil.can import frames

#: what the assertions read: a :class:`hil.testing.rig.Rig` (which calls them; typed loosely
#: so that this module does not import the rig's)
Rig = Any

__all__ = ["HilAssertionError", "expect_commands_match", "expect_dtc", "expect_no_dtc",
           "expect_no_reject", "expect_reaction", "expect_signal", "expect_state",
           "reaction_time"]

#: times closer than this are the same instant [s] (plant times summed from periods)
TIME_EPS_S = 1e-9

#: CTRL_STATUS reject counters -> the reasons each counts (hil/can/codec.py RejectReason)
STATUS_REJECT_COUNTERS = {"rej_crc": ("crc",), "rej_counter": ("counter_repeat", "counter_jump"),
                          "rej_range": ("out_of_range",), "rej_length": ("length",)}


class HilAssertionError(AssertionError):
    """An expectation on a rig's run did not hold (the message says when and by how much)."""


def _fmt(v: float) -> str:
    return f"{v:.4g}"


def _window(t: np.ndarray, between: tuple[float, float] | None) -> tuple[np.ndarray, str]:
    if between is None:
        return np.ones(t.shape, dtype=bool), "the whole run"
    t0, t1 = (float(x) for x in between)
    if not t0 <= t1:
        raise HilAssertionError(f"between=({t0:g}, {t1:g}): the start must not be after the end")
    return (t >= t0 - TIME_EPS_S) & (t <= t1 + TIME_EPS_S), f"[{t0:g}, {t1:g}] s"


def _call(name: str, first: object, **kw: object) -> str:
    args = [repr(first)] + [f"{k}={v!r}" for k, v in kw.items() if v is not None]
    return f"{name}({', '.join(args)})"


def _reason_at(rig: Rig, t: float, state: str) -> str:
    """The reason of the service's last change to ``state`` at or before ``t``."""
    reason = ""
    for te, kind, f in rig.events:
        if te > t + TIME_EPS_S:
            break
        if kind == "state" and f.get("new") == state:
            reason = str(f.get("reason", ""))
    return f" (reason: {reason})" if reason else ""


def _state_name(state: str) -> str:
    names = [s.name for s in frames.State]
    if state not in names:
        raise HilAssertionError(f"state {state!r}: allowed {', '.join(names)}")
    return state


def expect_state(rig: Rig, state: str, *, after: float = 0.0,
                 within_cycles: int | None = None, within_s: float | None = None,
                 throughout: tuple[float, float] | None = None, reason: str | None = None,
                 then: str | None = None) -> float:
    """The service is ``state`` (INIT, ACTIVE, SAFE, FAULT) at a tick at or after ``after``
    [s], at the latest ``within_cycles`` control periods or ``within_s`` [s] after it; or,
    with ``throughout=(t0, t1)``, at every tick of that window. Returns the time [s] of the
    first such tick (``throughout``: t0).

    ``reason``: the service's change to ``state`` (its event) names this text (e.g.
    ``"SWING_STATE"`` for "SWING_STATE stale"); ``then``: after that first tick the service
    comes back to state ``then`` and stays in it to the end of the run (a recovery)."""
    __tracebackhide__ = True  # pytest shows the user's line, not this one
    _state_name(state)
    if then is not None:
        _state_name(then)
    call = _call("expect_state", state, after=after or None, within_cycles=within_cycles,
                 within_s=within_s, throughout=throughout, reason=reason, then=then)
    if throughout is not None and (reason is not None or then is not None):
        raise HilAssertionError(f"{call}: reason= and then= go with after= (the first tick "
                                "in the state), not with throughout=")
    t, names = rig.states
    dt = rig.run().dt_s
    check: dict[str, Any] = {"kind": "state", "name": "state", "state": state, "text": call,
                             "failed_at": None}
    rig.checks.append(check)
    if t.size == 0:
        raise HilAssertionError(f"{call}: the run has no ticks")
    if throughout is not None:
        mask, where = _window(t, throughout)
        check["between"] = tuple(float(x) for x in throughout)
        idx = np.flatnonzero(mask)
        if idx.size == 0:
            raise HilAssertionError(f"{call}: no tick in {where} (the run: {t[0]:.3f} to "
                                    f"{t[-1]:.3f} s)")
        bad = [i for i in idx if names[i] != state]
        if bad:
            i = bad[0]
            check["failed_at"] = (float(t[i]), names[i])
            raise HilAssertionError(
                f"{call}: {names[i]} at t = {t[i]:.3f} s{_reason_at(rig, float(t[i]), names[i])}"
                f", {len(bad)} of {idx.size} ticks in {where} not {state}")
        return float(throughout[0])
    start = float(after)
    check["between"] = (start, float(t[-1]))
    after_idx = np.flatnonzero(t >= start - TIME_EPS_S)
    hit = next((i for i in after_idx if names[i] == state), None)
    if hit is None:
        seen = sorted({names[i] for i in after_idx})
        check["failed_at"] = (float(t[-1]), names[-1])
        raise HilAssertionError(f"{call}: never {state} at or after {start:g} s (the run ends "
                                f"at {t[-1]:.3f} s; states seen: {', '.join(seen) or 'none'})")
    t_hit = float(t[hit])
    limit_s = None
    if within_cycles is not None:
        limit_s = within_cycles * dt
    if within_s is not None:
        limit_s = within_s if limit_s is None else min(limit_s, within_s)
    check["first_t"] = t_hit
    if limit_s is not None:
        check["between"] = (start, start + limit_s)
        if t_hit - start > limit_s + TIME_EPS_S:
            check["failed_at"] = (start + limit_s, names[int(after_idx[0])])
            cycles = (t_hit - start) / dt
            before = names[int(after_idx[0])]
            raise HilAssertionError(
                f"{call}: first {state} at t = {t_hit:.3f} s{_reason_at(rig, t_hit, state)}, "
                f"{cycles:.0f} cycles ({(t_hit - start) * 1e3:.1f} ms) after {start:g} s > "
                f"{limit_s / dt:.0f} cycles ({limit_s * 1e3:.1f} ms); {before} until then")
    if reason is not None:
        said = _change_reason(rig, t_hit, state, start)
        if said is None or reason not in said:
            check["failed_at"] = (t_hit, state)
            got = "gave no reason" if not said else f"gave the reason {said!r}"
            raise HilAssertionError(f"{call}: {state} at t = {t_hit:.3f} s, but the service's "
                                    f"change to {state} {got}, which does not name {reason!r}")
    if then is not None:
        _expect_then(rig, call, check, t, names, hit, state, then)
    return t_hit


def _change_reason(rig: Rig, t_hit: float, state: str, start: float) -> str | None:
    """The reason of the service's last change to ``state`` in ``[start, t_hit]`` [s] (None:
    no such change: the service was in ``state`` already)."""
    said = None
    for te, kind, f in rig.events:
        if te > t_hit + TIME_EPS_S:
            break
        if kind == "state" and f.get("new") == state and te >= start - TIME_EPS_S:
            said = str(f.get("reason", ""))
    return said


def _expect_then(rig: Rig, call: str, check: dict[str, Any], t: np.ndarray, names: list[str],
                 hit: int, state: str, then: str) -> None:
    """``expect_state(..., then=...)``: from the tick ``hit`` on, the service comes back to
    ``then`` and stays in it to the run's last tick."""
    __tracebackhide__ = True
    back = next((i for i in range(hit, len(names)) if names[i] == then), None)
    if back is None:
        check["failed_at"] = (float(t[-1]), names[-1])
        raise HilAssertionError(
            f"{call}: {state} at t = {t[hit]:.3f} s, never {then} again to the end of the run "
            f"(t = {t[-1]:.3f} s: {names[-1]}{_reason_at(rig, float(t[-1]), names[-1])})")
    left = next((i for i in range(back, len(names)) if names[i] != then), None)
    check["back_t"] = float(t[back])
    if left is not None:
        check["failed_at"] = (float(t[left]), names[left])
        raise HilAssertionError(
            f"{call}: {state} at t = {t[hit]:.3f} s, {then} again at t = {t[back]:.3f} s, but "
            f"{names[left]} at t = {t[left]:.3f} s"
            f"{_reason_at(rig, float(t[left]), names[left])} before the end "
            f"(t = {t[-1]:.3f} s)")


def expect_signal(rig: Rig, name: str, *, abs_max: float | None = None,
                  min: float | None = None, max: float | None = None,
                  rms_max: float | None = None,
                  between: tuple[float, float] | None = None) -> None:
    """Signal ``name`` of the run's time series (``rig.series``: e_w [rad/s], p1 [bar],
    i_a_mA, ...) keeps ``|y| <= abs_max``, ``min <= y <= max`` and its RMS ``<= rms_max``
    over ``between=(t0, t1)`` [s] (default the whole run). Samples without a value (NaN:
    no tick output) are skipped; a window without any value fails."""
    __tracebackhide__ = True  # pytest shows the user's line, not this one
    call = _call("expect_signal", name, abs_max=abs_max, min=min, max=max, rms_max=rms_max,
                 between=between)
    if abs_max is None and min is None and max is None and rms_max is None:
        raise HilAssertionError(f"{call}: give a bound (abs_max, min, max or rms_max)")
    y = rig.signal(name)
    t = rig.signal("t")
    mask, where = _window(t, between)
    check: dict[str, Any] = {"kind": "signal", "name": name, "text": call, "failed_at": None,
                             "between": tuple(float(x) for x in between) if between else None,
                             "bounds": {"abs_max": abs_max, "min": min, "max": max}}
    rig.checks.append(check)
    ok = mask & np.isfinite(y)
    if not ok.any():
        raise HilAssertionError(f"{call}: no value of {name} in {where} (the run: "
                                f"{t[0]:.3f} to {t[-1]:.3f} s)" if t.size else
                                f"{call}: the run has no samples")
    rules = []  # (label, samples out of bounds, how far out, the bound, the relation)
    if abs_max is not None:
        rules.append((f"|{name}|", ok & (np.abs(y) > abs_max), np.abs(y), abs_max, "exceeds"))
    if max is not None:
        rules.append((name, ok & (y > max), y, max, "exceeds"))
    if min is not None:
        rules.append((name, ok & (y < min), -y, min, "is below"))
    for label, bad, excess, bound, rel in rules:
        if not bad.any():
            continue
        idx = np.flatnonzero(bad)
        i = int(idx[0])
        worst = int(idx[np.argmax(excess[idx])])
        shown = np.abs(y) if label.startswith("|") else y
        check["failed_at"] = (float(t[i]), float(y[i]))
        raise HilAssertionError(
            f"{call}: {label} = {_fmt(shown[i])} at t = {t[i]:.3f} s {rel} {_fmt(bound)}"
            f" (first of {idx.size} samples out of bounds in {where}; the worst "
            f"{_fmt(shown[worst])} at t = {t[worst]:.3f} s)")
    if rms_max is not None:
        rms = float(np.sqrt(np.mean(np.square(y[ok]))))
        if not rms <= rms_max:
            i = int(np.flatnonzero(ok)[np.argmax(np.abs(y[ok]))])
            check["failed_at"] = (float(t[i]), float(y[i]))
            raise HilAssertionError(f"{call}: RMS of {name} over {where} is {_fmt(rms)} > "
                                    f"{_fmt(rms_max)} (largest |{name}| {_fmt(abs(y[i]))} at "
                                    f"t = {t[i]:.3f} s)")


def expect_no_reject(rig: Rig, ignore: Sequence[str] = ("unknown_id",)) -> None:
    """Neither the controller nor the plant rejected a frame (E2E: CRC, alive counter,
    range, length, source; ``ignore``: reasons not counted, by default foreign identifiers,
    which a filtering bus would not even deliver)."""
    __tracebackhide__ = True  # pytest shows the user's line, not this one
    obs = rig.run()
    call = _call("expect_no_reject", "", ignore=tuple(ignore)).replace("'', ", "")
    rig.checks.append({"kind": "reject", "name": "rejects", "text": call, "failed_at": None})
    ctrl = {k: v for k, v in obs.rejects.items() if v and k not in ignore}
    plant = {k: v for k, v in (obs.plant_rejects or {}).items() if v and k not in ignore}
    if not ctrl and not plant:
        return
    parts = []
    if ctrl:
        first = _first_status_reject(rig, ctrl)
        parts.append(f"the controller rejected {sum(ctrl.values())} frame(s) ("
                     + ", ".join(f"{k} {v}" for k, v in sorted(ctrl.items())) + ")"
                     + (f", the first counted by t = {first[0]:.3f} s (CTRL_STATUS {first[1]})"
                        if first else ""))
        if first:
            rig.checks[-1]["failed_at"] = (first[0], 1.0)
    if plant:
        parts.append(f"the plant rejected {sum(plant.values())} VALVE_CMD frame(s) ("
                     + ", ".join(f"{k} {v}" for k, v in sorted(plant.items())) + ")")
    raise HilAssertionError(f"{call}: " + "; ".join(parts))


def _first_status_reject(rig: Rig, reasons: dict[str, int]) -> tuple[float, str] | None:
    """When a CTRL_STATUS reject counter of one of ``reasons`` first went up."""
    wanted = [c for c, rs in STATUS_REJECT_COUNTERS.items() if any(r in reasons for r in rs)]
    prev: dict[str, float] = {}
    for st in rig.ctrl_status:
        for c in wanted:
            v = st.get(c, 0.0)
            if v > prev.get(c, 0.0):
                return float(st["t"]), c
            prev[c] = v
    return None


def expect_dtc(rig: Rig, key: str, *, after: float = 0.0) -> None:
    """The fault memory (hil/diag; DM1 and UDS read it) had DTC ``key`` (the DTC table's
    key, e.g. ``swing_state_stale``) active at or after ``after`` [s] (lockstep rigs)."""
    __tracebackhide__ = True  # pytest shows the user's line, not this one
    from hil.diag.dtc import dtc_by_key

    table = dtc_by_key()
    call = _call("expect_dtc", key, after=after or None)
    rig.checks.append({"kind": "dtc", "name": key, "text": call, "failed_at": None})
    if key not in table:
        from purekit.suggest import did_you_mean

        raise HilAssertionError(f"{call}: no DTC {key!r} in the DTC table"
                                f"{did_you_mean(key, list(table))}; keys: {', '.join(table)}")
    seen = rig.dtcs.get(key)
    if seen is None or seen["last_t_s"] < after - TIME_EPS_S:
        d = table[key]
        active = ", ".join(sorted(rig.dtcs)) or "none"
        raise HilAssertionError(f"{call}: DTC {key} (SPN {d.spn} FMI {d.fmi}, UDS "
                                f"0x{d.uds_dtc:06X}) was not active at or after {after:g} s; "
                                f"active in the run: {active}")



def _dtc_line(key: str, seen: dict[str, Any] | None = None) -> str:
    """``key (SPN s FMI f, UDS 0xXXXXXX)`` of a DTC table key, with when the run had it
    active."""
    from hil.diag.dtc import dtc_by_key

    d = dtc_by_key()[key]
    when = (f" active {seen['first_t_s']:.3f} to {seen['last_t_s']:.3f} s" if seen else "")
    return f"{key} (SPN {d.spn} FMI {d.fmi}, UDS 0x{d.uds_dtc:06X}){when}"


def expect_no_dtc(rig: Rig, *keys: str, after: float = 0.0) -> None:
    """The fault memory (hil/diag) had none of the DTCs ``keys`` (none at all when no key is
    given) active at or after ``after`` [s] (lockstep rigs): what a fault the controller
    cannot see (an output fault, a plant fault, a valid but wrong reading) must leave."""
    __tracebackhide__ = True  # pytest shows the user's line, not this one
    from hil.diag.dtc import dtc_by_key

    table = dtc_by_key()
    call = _call("expect_no_dtc", ", ".join(keys), after=after or None).replace("'', ", "")
    if not keys:
        call = call.replace("''", "")
    rig.checks.append({"kind": "dtc", "name": ",".join(keys) or "dtcs", "text": call,
                       "failed_at": None})
    for key in keys:
        if key not in table:
            from purekit.suggest import did_you_mean

            raise HilAssertionError(f"{call}: no DTC {key!r} in the DTC table"
                                    f"{did_you_mean(key, list(table))}; keys: "
                                    f"{', '.join(table)}")
    active = {k: v for k, v in rig.dtcs.items()
              if v["last_t_s"] >= after - TIME_EPS_S and (not keys or k in keys)}
    if active:
        first = min(active.values(), key=lambda v: v["first_t_s"])
        rig.checks[-1]["failed_at"] = (float(first["first_t_s"]), 1.0)
        raise HilAssertionError(f"{call}: {len(active)} DTC(s) active at or after {after:g} s: "
                                + "; ".join(_dtc_line(k, v) for k, v in sorted(active.items())))


def reaction_time(rig: Rig, after: float = 0.0) -> dict[str, Any] | None:
    """The service's measured fault reaction from ``after`` [s] on (lockstep rigs; the fault
    policy's reaction, docs/spec/architecture.md "Fault policy"): the first tick at or after
    ``after`` that sent a neutral VALVE_CMD or was not ACTIVE (``t_s``), the inputs it had
    flagged stale or invalid (``inputs``), the newest valid frame of those the service held
    then, at the latest ``after`` (``last_fresh_s``), ``reaction_s`` = t_s - last_fresh_s,
    beside the service's own bound for its configuration (``bound_s``) and the safety limit
    (``limit_s``, hil/configs/safety.toml) [s]. None: the service kept commanding to the
    end."""
    from hil.common.safety import safety_limits

    obs = rig.run()
    reactions = getattr(obs, "reactions", None)
    if reactions is None:
        raise HilAssertionError(f"reaction_time: the rig's mode ({rig.config.mode}) does not "
                                "observe the service's inputs; use mode='lockstep'")
    hit = next((r for r in reactions if r[0] >= after - TIME_EPS_S), None)
    if hit is None:
        return None
    t_tick, flagged = hit
    fresh = [t for t in flagged.values() if math.isfinite(t)]
    last_fresh = min([float(after), *fresh])
    return {"reaction_s": t_tick - last_fresh, "t_s": t_tick, "last_fresh_s": last_fresh,
            "inputs": tuple(flagged), "bound_s": float(obs.reaction_bound_s),
            "limit_s": safety_limits().fault_reaction_max_ms * 1e-3}


def expect_reaction(rig: Rig, *, after: float, within_ms: float | None = None) -> float:
    """The measured fault reaction from ``after`` [s] on (:func:`reaction_time`: from the
    last fresh frame of the flagged inputs to the first neutral VALVE_CMD or non-ACTIVE tick)
    is at most ``within_ms`` [ms], the service's bound for its configuration and the safety
    limit (lockstep rigs). Returns the reaction time [s]."""
    __tracebackhide__ = True  # pytest shows the user's line, not this one
    call = _call("expect_reaction", "", after=after, within_ms=within_ms).replace("'', ", "")
    check: dict[str, Any] = {"kind": "state", "name": "state", "state": "SAFE", "text": call,
                             "failed_at": None, "between": (float(after), float(after))}
    rig.checks.append(check)
    r = reaction_time(rig, after)
    if r is None:
        t_end = float(rig.signal("t")[-1])
        check["failed_at"] = (t_end, "ACTIVE")
        raise HilAssertionError(f"{call}: no reaction: the service commanded at every tick "
                                f"from {after:g} s to the end ({t_end:.3f} s)")
    ms = r["reaction_s"] * 1e3
    check["between"] = (r["last_fresh_s"], r["t_s"])
    limits = [(r["bound_s"] * 1e3, "the service's bound for its configuration"),
              (r["limit_s"] * 1e3, "the safety limit")]
    if within_ms is not None:
        limits.insert(0, (float(within_ms), "within_ms"))
    for bound_ms, what in limits:
        if not ms <= bound_ms + 1e-6:
            check["failed_at"] = (r["t_s"], "SAFE")
            inputs = ", ".join(r["inputs"]) or "no input flagged"
            raise HilAssertionError(
                f"{call}: {ms:.1f} ms from the last fresh frame (t = {r['last_fresh_s']:.3f} s;"
                f" flagged: {inputs}) to the first neutral VALVE_CMD or non-ACTIVE tick "
                f"(t = {r['t_s']:.3f} s) > {bound_ms:.1f} ms, {what}")
    return float(r["reaction_s"])


def expect_commands_match(rig: Rig, reference: str | Path, *,
                          tolerance_mA: float | None = None) -> None:
    """The VALVE_CMD frames the rig's controller sent are, tick by tick, those of the
    controller log ``reference`` (a ``hil controller --log`` file, what ``hil replay``
    replays: tests/data/paper-flat-ref.blf) within ``tolerance_mA`` [mA] per solenoid
    (default one LSB of the DBC's current signal), with the same enable bit and as many
    ticks: the closed-loop replay regression of a rig run on the reference's scenario."""
    __tracebackhide__ = True  # pytest shows the user's line, not this one
    from hil.harness.replay import CURRENT_LSB_MA, SOLENOIDS, ReplayError, read_controller_log

    tol = CURRENT_LSB_MA if tolerance_mA is None else float(tolerance_mA)
    call = _call("expect_commands_match", str(reference), tolerance_mA=tolerance_mA)
    check: dict[str, Any] = {"kind": "signal", "name": "i_a_mA", "text": call,
                             "failed_at": None, "between": None, "bounds": {}}
    rig.checks.append(check)
    try:
        log = read_controller_log(reference)
    except ReplayError as exc:
        raise HilAssertionError(f"{call}: {exc}") from None
    sent = rig.decoded("VALVE_CMD")
    ref = list(log.ticks)
    if log.stop is not None and len(sent) == len(ref) + 1:
        ref.append(log.stop)  # the rig saw the controller's stop command too
    if len(sent) != len(ref):
        raise HilAssertionError(f"{call}: the rig's controller sent {len(sent)} VALVE_CMD, the "
                                f"reference {len(ref)} (its scenario's length and the rig's "
                                "must be the same)")
    worst = dict.fromkeys(SOLENOIDS, (0.0, 0))
    first: tuple[int, str, float, float] | None = None
    beyond = 0
    enable_first: int | None = None
    for k, (got, want) in enumerate(zip(sent, ref, strict=True)):
        out = False
        for s in SOLENOIDS:
            d = abs(got[s] - want.valve[s])
            if d > worst[s][0]:
                worst[s] = (d, k)
            if d > tol + TIME_EPS_S:
                out = True
                if first is None:
                    first = (k, s, want.valve[s], got[s])
        if int(got["enable"]) != int(want.valve.get("enable", 1)) and enable_first is None:
            enable_first = k
        beyond += out
    if first is None and enable_first is None:
        return
    worst_txt = ", ".join(f"{s} {d:.2f} mA at tick {k}" for s, (d, k) in worst.items())
    hint = ("; a deliberate change of the controller, its parameters or the service: record "
            "the reference again (hil replay --update-ref), hil replay locates the change "
            "open-loop")
    if first is not None:
        k, s, want_mA, got_mA = first
        check["name"] = f"{s}_mA"
        check["failed_at"] = (float(sent[k]["t"]), got_mA)
        raise HilAssertionError(
            f"{call}: VALVE_CMD {s} differs first at tick {k} (t = {sent[k]['t']:.3f} s): "
            f"reference {want_mA:.2f} mA, rig {got_mA:.2f} mA (|delta| "
            f"{abs(got_mA - want_mA):.2f} > {tol:g} mA); {beyond} of {len(ref)} ticks beyond;"
            f" the largest: {worst_txt}{hint}")
    assert enable_first is not None
    raise HilAssertionError(f"{call}: VALVE_CMD enable differs first at tick {enable_first} "
                            f"(t = {sent[enable_first]['t']:.3f} s): reference "
                            f"{int(ref[enable_first].valve.get('enable', 1))}, rig "
                            f"{int(sent[enable_first]['enable'])}{hint}")

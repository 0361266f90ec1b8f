"""A controller's CAN log -> the signals :func:`plant_emulator.identify.fit` takes.

The log is any format ``hil log`` reads (:func:`hil.can.logtap.open_reader`); its frames are
decoded with cantools through the DBC: ``SWING_STATE`` (omega), ``MOTOR_PRESSURES`` (p1, p2),
``LINK_ANGLES`` (q1, q2, q3) and ``VALVE_CMD`` (the solenoid currents i_a, i_b). The samples
are put on one uniform grid at ``SWING_STATE``'s cycle time from the DBC (linear
interpolation of the sensor frames, the valve command held from each frame to the next, as
the valve driver holds it); the spool follows the command through the valve model's 50 Hz lag
and the port flows come from the orifice model (docs/spec/arc.md, "Plant conventions").

Errors are one line naming the log and what is wrong (:class:`LogSignalsError`): no frame of
this DBC (a log of another bus), a signal missing, too short, a saturated valve or pressures
at the relief (the model without the relief and the stops would be fitted to data it does not
describe).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from hil.can.dbc import load_cantools
from hil.can.logtap import open_reader
from plant_emulator.identify import Signals, spool_positions, valve_flows
from plant_emulator.params import PlantParams
from plant_emulator.valve import spool_command

#: message -> signals the fit needs (DBC names)
NEEDED: dict[str, tuple[str, ...]] = {
    "SWING_STATE": ("omega",),
    "MOTOR_PRESSURES": ("p1", "p2"),
    "LINK_ANGLES": ("q1", "q2", "q3"),
    "VALVE_CMD": ("i_a", "i_b"),
}
#: the shortest log worth fitting [s] (the excitation scenario is 57 s)
MIN_DURATION_S = 10.0
#: the largest share of samples with the spool command at its stop (|x_cmd| >= 1) or a
#: chamber within RELIEF_MARGIN_BAR of the relief setting
MAX_SATURATED_SHARE = 0.01
#: a chamber this close to the relief setting counts as at the relief [bar]
RELIEF_MARGIN_BAR = 5.0


class LogSignalsError(ValueError):
    """A log that cannot be fitted (one line naming the file and what is wrong)."""

    user_error = True


@dataclass(frozen=True)
class DecodedLog:
    """Each needed message's samples: message -> (times [s], values (n, k) in NEEDED order)."""

    path: Path
    series: dict[str, tuple[np.ndarray, np.ndarray]]
    frames: int  #: frames read
    unknown: int  #: frames the DBC does not define


def decode_log(path: Path | str, dbc: Path | str) -> DecodedLog:
    """Read ``path`` and decode the :data:`NEEDED` signals through the DBC ``dbc``."""
    path = Path(path)
    db = load_cantools(dbc)
    by_id: dict[int, Any] = {}
    for name in NEEDED:
        try:
            by_id[db.get_message_by_name(name).frame_id] = db.get_message_by_name(name)
        except KeyError:
            raise LogSignalsError(f"DBC {dbc}: no message {name}: hil identify needs the "
                                  f"swing drive's DBC (dbc/excavator_swing.dbc)") from None
    rows: dict[str, list[list[float]]] = {n: [] for n in NEEDED}
    reader = open_reader(path)
    frames = unknown = 0
    try:
        for msg in reader:
            frames += 1
            m = by_id.get(msg.arbitration_id)
            if m is None:
                unknown += 1
                continue
            try:
                v = m.decode(bytes(msg.data), decode_choices=False, scaling=True)
            except Exception:  # noqa: BLE001 - a short or odd frame: not a sample
                continue
            rows[m.name].append([float(msg.timestamp)] + [float(v[s]) for s in NEEDED[m.name]])
    except Exception as exc:  # noqa: BLE001 - python-can readers raise many kinds
        raise LogSignalsError(f"LOG {path}: cannot read frame {frames + 1}: "
                              f"{exc or type(exc).__name__}") from None
    finally:
        stop = getattr(reader, "stop", None)
        if stop is not None:
            stop()
    if frames and unknown == frames:
        raise LogSignalsError(f"LOG {path}: none of its {frames} frames is defined in DBC {dbc}: "
                              "a log of another bus or another DBC (give it with --dbc)")
    missing = [n for n, r in rows.items() if len(r) < 2]
    if missing:
        raise LogSignalsError(f"LOG {path}: no {', '.join(missing)} frames (DBC {dbc}): "
                              "hil identify needs a controller's log with its inputs and "
                              "VALVE_CMD (hil controller --log)")
    series = {}
    for name, r in rows.items():
        a = np.asarray(r, dtype=float)
        a = a[np.argsort(a[:, 0], kind="stable")]
        series[name] = (a[:, 0], a[:, 1:])
    return DecodedLog(path, series, frames, unknown)


def log_signals(log: DecodedLog, plant: PlantParams, period_s: float, delay_s: float = 0.0
                ) -> Signals:
    """The fit's signals on a uniform grid of ``period_s`` [s] (module doc), each valve
    command reaching the valve ``delay_s`` [s] after its logged time."""
    s = log.series
    t0 = max(s[n][0][0] for n in NEEDED)
    t1 = min(s[n][0][-1] for n in ("SWING_STATE", "MOTOR_PRESSURES", "LINK_ANGLES"))
    if t1 - t0 < MIN_DURATION_S:
        raise LogSignalsError(f"LOG {log.path}: {max(t1 - t0, 0.0):.1f} s of the swing's "
                              f"signals together: too short to identify (at least "
                              f"{MIN_DURATION_S:g} s; record the identify-excitation scenario)")
    # times from the first common sample (a log's epoch stamps, ~1.7e9 s, would cost the
    # grid its uniformity in the last bits)
    t = np.arange(int(np.floor((t1 - t0) / period_s)) + 1) * period_s

    def interp(name: str, col: int) -> np.ndarray:
        tt, vv = s[name]
        return np.interp(t, tt - t0, vv[:, col])

    omega = interp("SWING_STATE", 0)
    p1, p2 = interp("MOTOR_PRESSURES", 0), interp("MOTOR_PRESSURES", 1)
    q = np.column_stack([interp("LINK_ANGLES", k) for k in range(3)])
    tv, iv = s["VALVE_CMD"]
    x_sent = np.array([spool_command(float(a), float(b), plant) for a, b in iv])
    held = np.clip(np.searchsorted(tv - t0, t, side="right") - 1, 0, tv.size - 1)
    x_cmd = x_sent[held]
    saturated = np.mean((np.abs(x_cmd) >= 1.0)
                        | (np.maximum(p1, p2) >= plant.p_relief - RELIEF_MARGIN_BAR))
    if saturated > MAX_SATURATED_SHARE:
        raise LogSignalsError(f"LOG {log.path}: the valve at its stop or a chamber at the "
                              f"relief in {100 * saturated:.1f} % of the samples (at most "
                              f"{100 * MAX_SATURATED_SHARE:g} %): saturated, the model does not "
                              "describe it; record the excitation with smaller commands")
    x_v = spool_positions(t, tv - t0, x_sent, plant, delay_s)
    Q1, Q2 = valve_flows(x_v, p1, p2, plant)
    return Signals(t, omega, p1, p2, q, Q1, Q2)

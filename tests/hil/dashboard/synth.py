"""Synthetic telemetry for the dashboard tests: records made by the real ``make_record``.

:func:`records` gives ``n`` ticks of 5 ms of a swing (ω a sine of 4 s period) with, on
purpose: one single-tick spike in e_ω (:data:`SPIKE_SEQ`, :data:`SPIKE_E_W`) that a
decimation must not hide, a SAFE stretch (:data:`SAFE_SEQ`), and two CRC rejects at
:data:`REJECT_SEQ`. The wall clock runs at ``wall_per_tick`` (lockstep-like when it is not
the 5 ms tick), so event placement by ``t_wall`` is tested as in a real lockstep run.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

from controller.types import Command, Diagnostics, Measurement
from hil.telemetry.record import make_event, make_record

DT = 0.005  #: tick [s]
T_WALL0 = 1_800_000_000.0  #: wall time of the first record [s]
SPIKE_SEQ = 321
SPIKE_E_W = 0.25  #: [rad/s], far above the noise-free error of the others (1e-3)
SAFE_SEQ = (400, 500)  #: [first, last) ticks in SAFE
REJECT_SEQ = 250


def _sample(k: int) -> tuple[Measurement, Command]:
    t = k * DT
    omega = 0.5 * math.sin(2 * math.pi * t / 4.0)
    e_w = SPIKE_E_W if k == SPIKE_SEQ else 1e-3 * math.sin(k)
    m = Measurement(t=t, omega=omega + e_w, p1=100.0 + 20 * omega, p2=30.0, Ps=255.0,
                    q=(0.5, 2.0, 1.5), omega_input=0.5)
    d = Diagnostics(omega_d=omega, omega_d_dot=0.0, omega_d_ddot=float("nan"), e_w=e_w,
                    P_L=70.0 + 20 * omega, P_Ld=70.0, P_Lds=0.0, e_p=20 * omega, Q_Ld=10.0,
                    Q_Lda=9.0, Q_Lds=1.0, robust_gain=0.3, u=omega / 2,
                    beta_hat=(1.0, 2.0, 110.0 + k / 100, 4.0, 0.0, -6.0))
    return m, Command(i_a_mA=300.0 * max(omega, 0), i_b_mA=300.0 * max(-omega, 0), diag=d)


def state_of(k: int) -> str:
    return "SAFE" if SAFE_SEQ[0] <= k < SAFE_SEQ[1] else "ACTIVE"


def records(n: int = 600, *, seq0: int = 0, t_mono0: float = 0.0,
            wall_per_tick: float = DT) -> list[dict[str, Any]]:
    """``n`` telemetry records (see the module doc)."""
    out = []
    for k in range(n):
        m, cmd = _sample(k)
        rejects = {"crc": 2 if k >= REJECT_SEQ else 0}
        out.append(make_record(seq0 + k, t_mono0 + k * DT, T_WALL0 + k * wall_per_tick,
                               state_of(k), m, cmd, 1e-4, 3e-4, rejects, 0))
    return out


def wall_of(k: float, wall_per_tick: float = DT) -> float:
    """Wall time of tick ``k`` (fractional ticks interpolate) [s]."""
    return T_WALL0 + k * wall_per_tick


def events(wall_per_tick: float = DT, n: int = 600) -> list[dict[str, Any]]:
    """The controller's events of :func:`records`: start, the two state changes, stop."""
    w = wall_per_tick
    return [
        make_event(1, 5000.0, wall_of(-0.5, w), "start", {"state": "INIT"}),
        make_event(2, 5000.1, wall_of(SAFE_SEQ[0] - 0.5, w), "state",
                   {"old": "ACTIVE", "new": "SAFE", "reason": "SWING_STATE stale",
                    "faults": 1}),
        make_event(3, 5000.2, wall_of(SAFE_SEQ[1] - 0.5, w), "state",
                   {"old": "SAFE", "new": "ACTIVE", "reason": "all inputs fresh",
                    "faults": 0}),
        make_event(4, 5000.3, wall_of(n - 0.5, w), "stop",
                   {"state": "ACTIVE", "reason": "end"}),
    ]


def write_jsonl(path: Path, objects: list[dict[str, Any]]) -> Path:
    path.write_text("".join(json.dumps(o) + "\n" for o in objects), encoding="utf-8")
    return path

"""The numbers that go into and come out of a controller, once per control period.

Data flows one way: frames -> codec -> :class:`Measurement` -> controller -> :class:`Command`
-> codec -> frames. Units are the paper's Table 1 units (bar, L/min, rad/s, s).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

from purekit.records import fast_constructor


@dataclass(frozen=True, slots=True)
class Measurement:
    """What the controller reads in one period (latest valid value of each input)."""

    t: float  #: controller time of this sample [s]
    omega: float  #: swing velocity [rad/s], positive = counter-clockwise seen from above
    p1: float  #: motor port 1 (A) pressure [bar]
    p2: float  #: motor port 2 (B) pressure [bar]
    Ps: float  #: pump supply pressure [bar]
    q: tuple[float, float, float]  #: link angles boom, stick, bucket [rad]
    omega_input: float  #: operator's commanded swing velocity [rad/s]


@dataclass(frozen=True, slots=True)
class Diagnostics:
    """Internal signals of one controller step, published by telemetry (NaN where unused)."""

    omega_d: float  #: desired velocity, eq. (7) [rad/s]
    omega_d_dot: float  #: desired acceleration [rad/s^2]
    omega_d_ddot: float  #: desired jerk [rad/s^3]
    e_w: float  #: velocity tracking error w - w_d [rad/s]
    P_L: float  #: measured load pressure p1 - p2 [bar]
    P_Ld: float  #: desired load pressure, eq. (14)+(20) [bar]
    P_Lds: float  #: robust part of P_Ld, eq. (20) [bar]
    e_p: float  #: pressure tracking error P_L - P_Ld [bar]
    Q_Ld: float  #: desired load flow, eq. (24)+(28) [L/min]
    Q_Lda: float  #: model-based part of Q_Ld, eq. (24) [L/min]
    Q_Lds: float  #: robust part of Q_Ld, eq. (28) [L/min]
    robust_gain: float  #: the braces factor of eq. (28) [(L/min)/bar]
    u: float  #: normalised spool opening command in [-1, 1]
    beta_hat: tuple[float, float, float, float, float, float] = field(
        default=(float("nan"),) * 6
    )  #: parameter estimates, eq. (23)


@dataclass(frozen=True, slots=True)
class Command:
    """What the controller writes in one period."""

    i_a_mA: float  #: solenoid A current [mA] (drives the spool to positive x_v: P->A, B->T)
    i_b_mA: float  #: solenoid B current [mA] (drives the spool to negative x_v: P->B, A->T)
    diag: Diagnostics


class SwingController(Protocol):
    """One interface for ARC, DRC and the PI baseline (numbers in, numbers out)."""

    def reset(self, m: Measurement) -> None:
        """Initialise from the first measurement (trajectory initialisation, eq. 27)."""

    def step(self, m: Measurement) -> Command:
        """Run one control period (the period is fixed at construction)."""

    def set_feedback_scale(self, scale: float) -> None:
        """Scale the feedback gains (1 = nominal; < 1 = the long-delay gains)."""


new_measurement = fast_constructor(Measurement)
new_diagnostics = fast_constructor(Diagnostics)
new_command = fast_constructor(Command)

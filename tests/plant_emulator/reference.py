"""The plant's state derivative composed from the reference functions of
:mod:`plant_emulator.valve` and :mod:`plant_emulator.machine` (slow; what the tests check
:func:`plant_emulator.physics.derivative_values`, the inlined copy the plant runs, against),
and the link-motion terms along arrays of angles."""

from __future__ import annotations

import math

import numpy as np

from plant_emulator.machine import (
    MachineTruth,
    default_machine_truth,
    gravity_torque,
    inertia_along,
    sin_moment_along,
)
from plant_emulator.params import PlantParams, PlantState
from plant_emulator.valve import anticavitation_flow, orifice_flows, relief_flow


def link_terms_along(
    q: np.ndarray, q_dot: np.ndarray, m_L: float, gravity: bool, m: MachineTruth | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """``I = I_c + I_cb m_L``, ``I' = grad(I).q'`` and ``A(q) + m_L B(q)`` along (N, 3) arrays
    of link angles [rad] and rates [rad/s] (machine ``m``, default ``machine.toml``)."""
    m = m or default_machine_truth()
    I, I_dot = inertia_along(m, q, q_dot, m_L)  # noqa: E741 - paper name; eq. (8)
    return I, I_dot, (sin_moment_along(m, q, m_L) if gravity else None)


def reference_derivative(
    params: PlantParams, I: float, I_dot: float, q: tuple[float, float, float],  # noqa: E741
    x_cmd: float,
    s: PlantState, locked_rotor: bool = False, machine: MachineTruth | None = None,
) -> PlantState:
    """The state derivative composed from the reference functions (slow; for tests)."""
    p = params
    Q1, Q2 = orifice_flows(s.x_v, s.p1, s.p2, p)
    q_i = p.C_im * (s.p1 - s.p2)  # eq. (3): cross-port leakage
    q_e1, q_e2 = p.C_em1 * (s.p1 - p.p_ref), p.C_em2 * (s.p2 - p.p_ref)  # external leakage
    bv = p.beta_e / p.V0
    w = 0.0 if locked_rotor else s.omega
    dp1 = bv * (Q1 - p.D_m * w - q_i - q_e1 - relief_flow(s.p1, p)
                + anticavitation_flow(s.p1, p))  # eq. (3)
    dp2 = bv * (-Q2 + p.D_m * w + q_i - q_e2 - relief_flow(s.p2, p)
                + anticavitation_flow(s.p2, p))  # eq. (3)
    if locked_rotor:
        dth = dw = 0.0
    else:
        T_loss = p.b_c * s.omega + p.F_c * math.tanh(s.omega / p.omega_smooth)  # eq. (1)
        T = (p.D_mp * (s.p1 - s.p2) - I_dot * s.omega - T_loss
             + gravity_torque(machine or default_machine_truth(), q, s.theta, p.alpha,
                              p.m_L))  # T_e = 0
        dth, dw = s.omega, T / I
    wn = p.spool_wn
    return PlantState(dth, dw, dp1, dp2, s.v_v,
                      wn * wn * (x_cmd - s.x_v) - 2.0 * p.spool_zeta * wn * s.v_v)

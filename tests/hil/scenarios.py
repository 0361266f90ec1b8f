"""Scenario files of the tests that run ``hil controller`` and ``hil emulator`` as processes
for a protocol session (UDS, DM1, XCP): level ground, the links held still, ideal sensors, an
operator profile of the test's own, long enough for the session."""

from __future__ import annotations


def still_links_scenario(name: str, description: str, operator_points: str,
                         duration_s: float = 300.0, interpolation: str = "step") -> str:
    """The scenario TOML: ``operator_points`` is the ``[operator] points`` array (TOML text:
    ``[[t_s, omega_input_rad_s], ...]``) with its ``interpolation``, ``duration_s`` [s]."""
    return f"""
name = "{name}"
description = "{description}"
duration_s = {duration_s}
slope_deg = 0.0
m_L_1000kg = 1.0
[operator]
interpolation = "{interpolation}"
points = {operator_points}
[links]
kind = "cosine"
q0_deg = [30.0, 120.0, 90.0]
amplitude_deg = [0.0, 0.0, 0.0]
period_s = 8.0
[initial]
theta_rad = 0.0
omega_rad_s = 0.0
p1_bar = 30.0
p2_bar = 30.0
[sensors]
preset = "ideal"
"""

"""Pump pressure ripple as the machine's pressure transducers see it.

An axial piston pump with ``z`` pistons at ``n`` rpm delivers its flow in ``z`` pulses per
revolution: a pressure ripple at ``f = z n / 60`` (9 pistons at 2000 rpm: 300 Hz) on the
lines it feeds. The sensor model adds it to the sampled pressures as a sinusoid

    ripple(t) = a * sin(2 pi f t + phi_line)        [bar]

with one phase per line (p1, p2, Ps): the wave reaches each transducer after its own line
transit, so the lines are not in phase. The phases are drawn once per run, uniformly in
[0, 2 pi), from the run's seed on a stream of their own (the white noise stream of
:mod:`plant_emulator.sensors` is unchanged by the ripple).

Why it is a measurement effect and not a plant input: the motor chamber filters a supply
pressure wave through the metering orifice and its own compliance, a first-order lag whose
corner (``beta_e/V0 * dQ/dp``, about 45 1/s at half opening, 200 bar) lies near 7 Hz, so
at 300 Hz less than 3 % of the wave moves the chamber pressure and the swing; the
transducer in the line sees the wave itself. Modelled here: the wave at full amplitude in
all three lines (an upper bound: the tank-side line carries less in practice).

Sampled at 200 Hz the 300 Hz wave aliases to |300 - 200| = 100 Hz, the Nyquist frequency:
``sin(3 pi k + phi) = (-1)^k sin(phi)``, a sample-to-sample alternation of amplitude
``a |sin(phi)|`` (and of ``a |sin(phi_1) - sin(phi_2)|`` in ``P_L = p1 - p2``).
"""

from __future__ import annotations

import math

import numpy as np

#: the extra entropy word of the ripple's phase stream (any constant; "RIPL" in ASCII)
PHASE_STREAM = 0x5249504C


class PumpRipple:
    """The ripple of one run: ``values(t) -> (dp1, dp2, dPs)`` [bar].

    ``frequency_hz`` >= 0 and ``amplitude_bar`` >= 0 (either 0: no ripple); ``seed`` the run's
    seed (the phases are a function of it only).
    """

    def __init__(self, frequency_hz: float, amplitude_bar: float, seed: int = 0) -> None:
        if not (math.isfinite(frequency_hz) and frequency_hz >= 0.0):
            raise ValueError(f"ripple frequency must be >= 0 Hz, got {frequency_hz!r}")
        if not (math.isfinite(amplitude_bar) and amplitude_bar >= 0.0):
            raise ValueError(f"ripple amplitude must be >= 0 bar, got {amplitude_bar!r}")
        self.frequency_hz = float(frequency_hz)
        self.amplitude_bar = float(amplitude_bar)
        rng = np.random.default_rng([int(seed), PHASE_STREAM])
        p = rng.uniform(0.0, 2.0 * math.pi, 3)
        #: phases of the wave at t = 0 in the p1, p2 and Ps lines [rad]
        self.phases: tuple[float, float, float] = (float(p[0]), float(p[1]), float(p[2]))
        self._w = 2.0 * math.pi * self.frequency_hz

    @property
    def active(self) -> bool:
        """True when the ripple is not zero."""
        return self.frequency_hz > 0.0 and self.amplitude_bar > 0.0

    def values(self, t: float) -> tuple[float, float, float]:
        """The ripple in the p1, p2 and Ps lines at time ``t`` [s], in bar."""
        a, wt = self.amplitude_bar, self._w * t
        f1, f2, fs = self.phases
        return a * math.sin(wt + f1), a * math.sin(wt + f2), a * math.sin(wt + fs)

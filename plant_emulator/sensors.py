"""What a controller reads of the plant: sampled, optionally noisy and quantised sensor values.

Per sample, each signal is ``quantise(truth + sigma * N(0, 1), step)`` with independent white
Gaussian noise (a seeded ``numpy`` generator: the same seed gives the same readings; drawn
:data:`NOISE_BLOCK` samples at a time, the same stream as one draw of 8 per sample) and
``quantise(x, step) = step * round(x / step)`` (no quantisation for step 0).

Sampling: with ``rate_hz > 0`` a new sample is taken at the first :meth:`SensorModel.read` at or
after each grid time ``k / rate_hz``; reads in between return the held sample. ``rate_hz = 0``
takes a fresh sample at every read.

Presets (docs/spec/architecture.md "Sensor model defaults"):

* ``ideal`` (default in batch simulation): no noise, no quantisation.
* ``realistic`` (default in the emulator): sigma_omega 2e-4 rad/s, sigma_p 0.2 bar (each of
  p1, p2, Ps), sigma_q 0.5 mrad (each link angle), then quantisation at the DBC-like
  resolutions 1e-4 rad/s, 0.02 bar, 1e-4 rad (idempotent if the DBC encodes the same steps).
* ``machine`` (the sensors of a real excavator, docs/tuning.md §5): sigma_omega 1e-3 rad/s (a
  MEMS gyro at this bandwidth), sigma_p 1 bar (0-400 bar transducers), sigma_q 1 mrad, the same
  quantisation, plus the pump's pressure ripple (:mod:`plant_emulator.ripple`: 300 Hz =
  9 pistons x 2000 rpm / 60, 2 bar, on p1, p2 and Ps, aliased by the 200 Hz sampling).

Pump ripple (``ripple_hz``, ``ripple_bar``; both > 0 to be on) is added to the true pressures
before the noise, at the sample time, with one phase per line drawn from the seed on a stream
of its own (the noise draws are the same with or without it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any, Protocol

import numpy as np

from plant_emulator.ripple import PumpRipple
from purekit.records import fast_constructor
from purekit.schema import Key


class SensorConfigError(ValueError):
    """Bad sensor configuration (unknown preset or field, negative value)."""

    user_error = True


#: largest value of each field (a sensor worse than this is not a sensor) [Hz, rad/s, rad, bar]
SENSOR_LIMITS: dict[str, float] = {
    "rate_hz": 1e5, "sigma_omega": 3.0, "sigma_theta": 10.0, "sigma_p": 100.0,
    "sigma_q": 1.0, "quant_omega": 3.0, "quant_theta": 10.0, "quant_p": 100.0, "quant_q": 1.0,
    "ripple_hz": 1e5, "ripple_bar": 100.0,
}
#: field -> rule: >= 0 (0 = off) and at most its limit
SENSOR_RULES: dict[str, Key] = {f: Key(f, float, 0.0, hi) for f, hi in SENSOR_LIMITS.items()}


@dataclass(frozen=True, slots=True)
class SensorConfig:
    """Sensor sampling, noise and quantisation (all >= 0; 0 means off)."""

    rate_hz: float = 200.0  #: sampling rate [Hz]; 0 = sample at every read
    sigma_omega: float = 0.0  #: swing velocity noise std [rad/s]
    sigma_theta: float = 0.0  #: swing angle noise std [rad]
    sigma_p: float = 0.0  #: pressure noise std, p1, p2 and Ps [bar]
    sigma_q: float = 0.0  #: link angle noise std [rad]
    quant_omega: float = 0.0  #: swing velocity quantisation step [rad/s]
    quant_theta: float = 0.0  #: swing angle quantisation step [rad]
    quant_p: float = 0.0  #: pressure quantisation step [bar]
    quant_q: float = 0.0  #: link angle quantisation step [rad]
    ripple_hz: float = 0.0  #: pump pressure ripple frequency [Hz] (plant_emulator.ripple)
    ripple_bar: float = 0.0  #: pump pressure ripple amplitude, each of p1, p2, Ps [bar]

    def __post_init__(self) -> None:
        for f in fields(self):
            SENSOR_RULES[f.name].check(getattr(self, f.name), f"sensors.{f.name}",
                                       SensorConfigError)

    @property
    def noisy(self) -> bool:
        """True if any noise is on."""
        return any(s > 0.0 for s in (self.sigma_omega, self.sigma_theta, self.sigma_p,
                                     self.sigma_q))

    @property
    def rippled(self) -> bool:
        """True if the pump ripple is on (a frequency and an amplitude above 0)."""
        return self.ripple_hz > 0.0 and self.ripple_bar > 0.0

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> SensorConfig:
        """A named preset (``ideal``, ``realistic``, ``machine``) with some fields replaced."""
        if name not in PRESETS:
            raise SensorConfigError(
                f"unknown sensor preset {name!r}; allowed: {', '.join(PRESETS)}"
            )
        return replace(PRESETS[name], **overrides)


PRESETS: dict[str, SensorConfig] = {
    "ideal": SensorConfig(),
    "realistic": SensorConfig(
        sigma_omega=2e-4, sigma_p=0.2, sigma_q=0.5e-3,
        quant_omega=1e-4, quant_p=0.02, quant_q=1e-4,
    ),
    "machine": SensorConfig(
        sigma_omega=1e-3, sigma_p=1.0, sigma_q=1e-3,
        quant_omega=1e-4, quant_p=0.02, quant_q=1e-4,
        ripple_hz=300.0, ripple_bar=2.0,  # 9 pistons x 2000 rpm / 60; amplitude [bar]
    ),
}



def sensor_preset(name: str) -> SensorConfig:
    """The named preset (``ideal``, ``realistic``, ``machine``); SensorConfigError for other
    names."""
    return SensorConfig.preset(name)


#: field names a scenario's ``[sensors]`` table may set (besides ``preset``)
SENSOR_FIELDS: tuple[str, ...] = tuple(f.name for f in fields(SensorConfig))


@dataclass(frozen=True, slots=True)
class SensorReading:
    """One sample of everything the sensors measure."""

    t: float  #: sample time [s]
    omega: float  #: swing velocity [rad/s]
    theta: float  #: swing angle [rad] (logs only)
    p1: float  #: chamber 1 pressure [bar]
    p2: float  #: chamber 2 pressure [bar]
    Ps: float  #: supply pressure [bar]
    q: tuple[float, float, float]  #: link angles [rad]


def quantise(x: float, step: float) -> float:
    """``step * round(x / step)``; identity for ``step == 0``."""
    return step * round(x / step) if step > 0.0 else x


#: noise draws made at once (the same stream as one ``standard_normal(8)`` per sample)
NOISE_BLOCK = 512


class Sampled(Protocol):
    """What a sensor reads: a :class:`~plant_emulator.plant.Plant` (its :meth:`sample`)."""

    def sample(self) -> tuple[float, float, float, float, float, float,
                              tuple[float, float, float]]:
        """``(t, theta, omega, p1, p2, Ps, q)`` now [s, rad, rad/s, bar, bar, bar, rad]."""


class SensorModel:
    """Samples a :class:`~plant_emulator.plant.Plant` like the machine's sensors would."""

    def __init__(self, config: SensorConfig, seed: int = 0) -> None:
        self.config = config
        self._rng = np.random.default_rng(seed)
        self._period = 1.0 / config.rate_hz if config.rate_hz > 0.0 else 0.0
        self._t_next = -math.inf
        self._last: SensorReading | None = None
        c = config
        self._exact = not c.noisy and not c.rippled and not any(
            (c.quant_omega, c.quant_theta, c.quant_p, c.quant_q))  # reading = truth
        self._ripple = PumpRipple(c.ripple_hz, c.ripple_bar, seed) if c.rippled else None
        #: the current block of NOISE_BLOCK rows of 8 normals, its rows as lists (what
        #: measure() reads; made when first needed) and the next row's index in it
        self._block = np.empty((0, 8))
        self._noise: list[list[float]] | None = []
        self._noise_at = 0
        self._noisy = c.noisy
        self._quantised = any((c.quant_omega, c.quant_theta, c.quant_p, c.quant_q))

    def read(self, plant: Sampled) -> SensorReading:
        """The latest sample at the plant's current time (a new one if one is due)."""
        t, th, w, p1, p2, Ps, q = plant.sample()
        if self._last is not None and t < self._t_next:
            return self._last
        if self._exact:
            self._last = _new_reading(t, w, th, p1, p2, Ps, q)
        else:
            self._last = self.measure(t, w, th, p1, p2, Ps, q)
        if self._period > 0.0:
            k = math.floor(t / self._period + 1e-6)
            self._t_next = (k + 1) * self._period - 1e-9
        return self._last

    @property
    def exact(self) -> bool:
        """True when a reading is the truth itself (no noise, ripple or quantisation)."""
        return self._exact

    @property
    def quantised(self) -> bool:
        """True when any quantisation step is on."""
        return self._quantised

    @property
    def ripple(self) -> PumpRipple | None:
        """The pump ripple of this run (None when off)."""
        return self._ripple

    def fresh_at_every(self, interval_s: float) -> bool:
        """True when reads ``interval_s`` apart [s] each take a new sample (the rate is 0,
        or its period is no longer than the interval)."""
        return self._period <= interval_s * (1.0 + 1e-9)

    def normals_ahead(self, count: int) -> np.ndarray:
        """The standard normals of the next ``count`` noisy samples, ``(count, 8)``: the
        rows :meth:`measure` would draw next, in order (the model moves past them, so reads
        afterwards go on with the stream). For the compiled batch loop: the blocks it needs
        are drawn in one call (the same stream as one block at a time) and stay arrays."""
        out = np.empty((count, 8))
        at, block = self._noise_at, self._block
        take = min(count, block.shape[0] - at)
        out[:take] = block[at:at + take]
        rest = count - take
        if rest <= 0:
            self._noise_at = at + take
            return out
        n_blocks = -(-rest // NOISE_BLOCK)
        drawn = self._rng.standard_normal((n_blocks * NOISE_BLOCK, 8))
        out[take:] = drawn[:rest]
        last = (n_blocks - 1) * NOISE_BLOCK  # the last block drawn is the current one
        self._block, self._noise, self._noise_at = drawn[last:], None, rest - last
        return out

    def _normals(self) -> list[float]:
        """The next 8 standard normals of the seeded stream (drawn NOISE_BLOCK at a time)."""
        i = self._noise_at
        if i >= self._block.shape[0]:
            self._refill()
            i = 0
        if self._noise is None:  # a block normals_ahead() drew
            self._noise = self._block.tolist()
        self._noise_at = i + 1
        return self._noise[i]

    def prepare(self) -> None:
        """Draw the next block of noise now if the next noisy sample would have to (every
        :data:`NOISE_BLOCK` samples). The stream is the same, drawn earlier: a real-time
        loop calls this in its idle time, after the period's frames are out, so that no
        sample waits for the draw (docs/realtime.md, the sensor set late every 0.5 s)."""
        if self._noisy and self._noise_at >= self._block.shape[0]:
            self._refill()

    def _refill(self) -> None:
        """The next NOISE_BLOCK rows of 8 standard normals of the seeded stream."""
        self._block = self._rng.standard_normal((NOISE_BLOCK, 8))
        self._noise = self._block.tolist()
        self._noise_at = 0

    def measure(
        self, t: float, omega: float, theta: float, p1: float, p2: float, Ps: float,
        q: tuple[float, float, float],
    ) -> SensorReading:
        """One sample from true values (pump ripple, noise, then quantisation)."""
        c = self.config
        if self._ripple is not None:
            r1, r2, rs = self._ripple.values(t)
            p1, p2, Ps = p1 + r1, p2 + r2, Ps + rs
        if self._noisy:
            n = self._normals()
            omega += c.sigma_omega * n[0]
            theta += c.sigma_theta * n[1]
            p1 += c.sigma_p * n[2]
            p2 += c.sigma_p * n[3]
            Ps += c.sigma_p * n[4]
            q = (q[0] + c.sigma_q * n[5], q[1] + c.sigma_q * n[6], q[2] + c.sigma_q * n[7])
        if not self._quantised:  # quantise(x, 0) is x
            return _new_reading(t, omega, theta, p1, p2, Ps, q)
        qq = c.quant_q
        return _new_reading(
            t,
            quantise(omega, c.quant_omega),
            quantise(theta, c.quant_theta),
            quantise(p1, c.quant_p),
            quantise(p2, c.quant_p),
            quantise(Ps, c.quant_p),
            (quantise(q[0], qq), quantise(q[1], qq), quantise(q[2], qq)),
        )


_new_reading = fast_constructor(SensorReading)

"""``hil bench``: the real-time figures and their goals, measured on this machine.

Four measurements, each reported with its goal (numbers, never pass/fail asserts in tests):

1. **demo series**: ``runs`` real-time demos in a row (paper-flat, 10 s, realistic sensors,
   telemetry on, the plant in its own process), each against a lockstep run with the same
   sensor seed: ACTIVE fraction, overruns, plant clock slips, SAFE episodes, tick lateness
   p99, sensor-set-received -> VALVE_CMD-sent p99, RMS e_w and its ratio to lockstep;
2. **loaded**: the same demo with the other core kept busy by a spinning process (started and
   stopped here): SAFE episodes and lateness p99;
3. **controller alone**: one tick of the service (drain and decode the inputs, ARC step,
   limits, encode, send, telemetry hand-off to a real Zenoh publisher), on virtual time fed
   with recorded-like frames: p50 / p99; and the floor under it in CPython, the tick's bare
   system calls (:mod:`hil.bench.iofloor`), back to back and once per control period;
4. **long run**: one real-time demo of ``long_s`` seconds: overruns, and the resident memory
   of both processes sampled every few seconds after the first minute (max - min).

While each real-time demo runs, the host's CPU steal is read a few times a second; the
demo's ticks are then split into those that ran while the host left this machine alone and
the rest (:mod:`hil.bench.hostsplit`), and :func:`attribution` says how many runs met every
goal (and for each run that missed: which goals, with how much steal), how many of the quiet
runs did, and how the misses rank with the host's steal: on a virtual machine a series can
tell the host from the loop (docs/realtime.md, the host's CPU steal).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import platform
import re
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np

from controller.params import ControllerParams, load_controller_params
from hil.app import ServiceSetup, build_service, input_bus
from hil.bench import hostsplit, iofloor
from hil.can.bus import open_bus
from hil.can.codec import Codec
from hil.common.child import code_command, hil_command
from hil.harness.demo import demo_cpus
from hil.rt.clock import VirtualClock
from hil.rt.stats import Histogram
from hil.runs.join import read_csv
from hil.service.config import ServiceConfig
from plant_emulator.scenario import load_scenario

#: the real-time goals (figure -> (comparison, value, unit)); docs/performance.md lists them
GOALS: dict[str, tuple[str, float, str]] = {
    "active_fraction": (">=", 1.0, ""),
    "overruns": ("<=", 0, ""),
    "plant_clock_slips": ("<=", 0, ""),
    "safe_episodes": ("<=", 0, ""),
    "lateness_p99_ms": ("<=", 0.2, "ms"),
    "sample_to_command_p99_ms": ("<=", 1.5, "ms"),
    "rms_vs_lockstep": ("<=", 1.05, "x"),
    "loaded_safe_episodes": ("<=", 0, ""),
    "loaded_lateness_p99_ms": ("<=", 0.5, "ms"),
    "tick_p50_us": ("<=", 50.0, "us"),
    "tick_p99_us": ("<=", 150.0, "us"),
    "long_overruns": ("<=", 0, ""),
    "long_rss_growth_mb": ("<=", 20.0, "MB"),
}


def machine_info() -> dict[str, Any]:
    """What machine and software the figures come from."""
    cpu = ""
    with contextlib.suppress(OSError):
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    versions = {}
    for dist in ("swing-hil", "python-can", "cantools", "eclipse-zenoh", "numpy", "numba"):
        try:
            versions[dist] = version(dist)
        except PackageNotFoundError:
            versions[dist] = "-"
    return {"cpu": cpu, "cpus": os.cpu_count(), "kernel": platform.release(),
            "python": platform.python_version(), "load_average": os.getloadavg(),
            "versions": versions, "uid": os.getuid()}


@contextlib.contextmanager
def _telemetry() -> Iterator[Any]:
    from hil.telemetry.service import ServiceTelemetry, free_loopback_port, open_publisher
    from hil.telemetry.zenoh_config import ZenohOptions

    pub, _ = open_publisher(ZenohOptions(listen=(f"tcp/127.0.0.1:{free_loopback_port()}",)),
                            "bench", status=None)
    tel = ServiceTelemetry(pub)
    try:
        yield tel
    finally:
        tel.close()


#: a run whose busiest CPU lost at least this much to the host [ms] is named in the progress
STEAL_REPORT_MS = 50.0
#: how often the host's steal is read while a demo runs [s] (10 s demos / the long run), and
#: the long run's resident memory [s]
STEAL_POLL_S = 0.2
#: the DemoFigures fields filled from hostsplit.split_ticks (same names)
SPLIT_FIGURES = ("quiet_fraction", "quiet_late_ticks", "stolen_late_ticks",
                 "quiet_lateness_p99_ms", "quiet_safe_entries", "stolen_safe_entries")
STEAL_POLL_LONG_S = 0.5
RSS_POLL_S = 5.0


def host_steal_ms(stat: Path = Path("/proc/stat")) -> list[float]:
    """CPU time the hypervisor gave to others while this machine's CPUs wanted it
    ("steal", the 8th field of each ``cpuN`` line of ``/proc/stat``), per CPU [ms] since
    boot; empty where the kernel does not say (not Linux, no virtualisation accounting). A
    tick that is late while its CPU was stolen was held back by the host, not by this
    process (docs/realtime.md)."""
    try:
        text = stat.read_text()
    except OSError:
        return []
    per_s = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    out = []
    for line in text.splitlines():
        f = line.split()
        if len(f) > 8 and f[0].startswith("cpu") and f[0] != "cpu":
            out.append(1e3 * int(f[8]) / per_s)
    return out


def steal_between(before: list[float], after: list[float]) -> float:
    """The largest per-CPU steal between two :func:`host_steal_ms` readings [ms] (NaN when
    the kernel does not say)."""
    if not before or len(before) != len(after):
        return math.nan
    return max(a - b for a, b in zip(after, before, strict=True))


def _rss_mb(pid: int) -> float:
    with contextlib.suppress(OSError):
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return math.nan


@dataclass
class DemoFigures:
    """The figures of one real-time demo."""

    seed: int
    active_fraction: float
    overruns: int
    plant_clock_slips: int  #: the plant clock's slips and the stalls it caught up (each a miss)
    safe_episodes: int
    lateness_p99_ms: float
    sample_to_command_p99_ms: float
    compute_p50_ms: float
    compute_p99_ms: float
    rms_e_w: float
    rms_lockstep: float = math.nan
    #: how the ticks used the sensor sets, and the loop-delay gains (``metrics.json``'s
    #: ``bus.*``; NaN for a demo that does not write them): ticks that sent a command from
    #: the previous sample, sets no tick used, and switches to or from the long-delay gains
    ticks_without_new_set: float = math.nan
    sets_unused: float = math.nan
    long_delay_switches: float = math.nan
    #: the loop's delay in the run (``metrics.json``'s ``bus``): the estimate ARC-N was told
    #: (p50; its horizon is that rounded to 0.5 ms sub-steps), and the mean time from a
    #: sample to the plant step its command acted from (the plant's counts) [ms]; lockstep's
    #: commands act at their sample (docs/performance.md, real time against lockstep)
    loop_delay_estimate_p50_ms: float = math.nan
    applied_after_sample_ms: float = math.nan
    host_steal_ms: float = math.nan  #: the most any one CPU was stolen during the run [ms]
    #: the ticks split by the host's steal (hil/bench/hostsplit.py): fraction of ticks in quiet
    #: intervals, late ticks in quiet / stolen intervals, lateness p99 of the quiet ticks
    quiet_fraction: float = math.nan
    quiet_late_ticks: float = math.nan
    stolen_late_ticks: float = math.nan
    quiet_lateness_p99_ms: float = math.nan
    quiet_safe_entries: float = math.nan  #: SAFE episodes that began in a quiet interval
    stolen_safe_entries: float = math.nan  #: ... while the host was taking CPU time
    rss: list[tuple[float, float, float]] = field(default_factory=list)  #: (t, ctrl, plant) MB

    @property
    def rms_vs_lockstep(self) -> float:
        return self.rms_e_w / self.rms_lockstep if self.rms_lockstep else math.nan


def _figures(doc: dict[str, Any], seed: int) -> DemoFigures:
    """The figures of one demo's ``metrics.json``."""
    b = doc["bus"]
    return DemoFigures(
        seed=seed, active_fraction=float(doc["active_fraction"]), overruns=int(b["overruns"]),
        # a stall the plant caught up (the plant alone stalled) is a miss as a slip is
        plant_clock_slips=int(doc.get("plant_clock_slips", 0))
        + int(doc.get("plant_stalls_caught_up", 0)),
        safe_episodes=int(doc.get("safe_episodes", 0)),
        lateness_p99_ms=float(b["lateness_p99_ms"]),
        sample_to_command_p99_ms=float(b["sample_to_command_p99_ms"]),
        compute_p50_ms=float(b["compute_p50_ms"]), compute_p99_ms=float(b["compute_p99_ms"]),
        rms_e_w=float(doc["rms_e_w"]),
        ticks_without_new_set=float(b.get("ticks_without_new_set", math.nan)),
        sets_unused=float(b.get("sets_unused", math.nan)),
        long_delay_switches=float(b.get("long_delay_switches", math.nan)),
        loop_delay_estimate_p50_ms=float(b.get("loop_delay_estimate_p50_ms", math.nan)),
        applied_after_sample_ms=_applied_mean_ms(b.get("actuation_emulator")),
    )


def _applied_mean_ms(actuation: dict[str, Any] | None) -> float:
    """The mean time from a sample to the plant step its command acted from [ms] (NaN: a
    plant that does not count them)."""
    v = (actuation or {}).get("applied_after_sample_mean_ms")
    return float(v) if v is not None else math.nan


def _scenario_file(folder: Path, duration_s: float) -> Path:
    """paper-flat as a scenario file of ``duration_s`` seconds (checked by loading it)."""
    base = load_scenario("paper-flat")
    text = Path(base.source).read_text()
    text = re.sub(r"(?m)^duration_s\s*=.*$", f"duration_s = {duration_s!r}", text)
    text = re.sub(r'(?m)^name\s*=.*$', f'name = "paper-flat-{duration_s:g}s"', text)
    path = folder / f"paper-flat-{duration_s:g}s.toml"
    path.write_text(text)
    if load_scenario(path).duration_s != duration_s:  # pragma: no cover - a changed file
        raise RuntimeError(f"bench: could not set duration_s in {base.source}")
    return path


def demo_once(params: ControllerParams, seed: int, duration_s: float = 10.0,
              lockstep: bool = False, sample_rss: bool = False,
              j1939: bool = False) -> DemoFigures:
    """One ``hil demo`` (real time, telemetry on; or lockstep) in a fresh process, as a user
    runs it, and the figures of its ``metrics.json``.

    A fresh process each time: run inside this long-lived one, each demo shared the heap of
    every run before it (hundreds of MB after a few runs), and the collector's passes over it
    stalled the tick thread by up to 130 ms."""
    from hil.telemetry.service import free_loopback_port

    with tempfile.TemporaryDirectory(prefix="hil-bench-") as d:
        folder = Path(d)
        sc = _scenario_file(folder, duration_s)
        out = folder / "run"
        cmd = [*hil_command("demo"), "--quiet", "--scenario", str(sc),
               "--controller", "arc", "--params", params.source, "--sensors", "realistic",
               "--seed", str(seed), "--zenoh-listen",
               f"tcp/127.0.0.1:{free_loopback_port()}", "--out", str(out)]
        if lockstep:
            cmd.append("--lockstep")
        if j1939:  # both sides J1939 nodes (docs/spec/j1939.md)
            cmd.append("--j1939")
        samples: list[tuple[float, float, float]] = []
        t0 = time.monotonic()
        steal0 = host_steal_ms()
        steals: list[hostsplit.Sample] = [(t0, steal0)]
        poll_s = STEAL_POLL_LONG_S if sample_rss else STEAL_POLL_S
        next_rss = t0 + RSS_POLL_S
        proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                text=True)
        try:
            while proc.poll() is None:
                time.sleep(poll_s)
                steals.append((time.monotonic(), host_steal_ms()))
                if sample_rss and proc.poll() is None and time.monotonic() >= next_rss:
                    next_rss += RSS_POLL_S
                    kids = _children(proc.pid)
                    plant = _rss_mb(kids[0]) if kids else math.nan
                    samples.append((time.monotonic() - t0, _rss_mb(proc.pid), plant))
            _, err = proc.communicate()
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        if proc.returncode != 0:
            raise RuntimeError(f"bench: hil demo exited {proc.returncode}: {err[-2000:]}")
        for line in err.splitlines():
            if "loop delay" in line:  # the service's long-delay switch: worth seeing here
                print(f"  seed {seed}: {line.strip()}", file=sys.stderr)
        fig = _figures(json.loads((out / "metrics.json").read_text()), seed)
        steals.append((time.monotonic(), host_steal_ms()))
        fig.host_steal_ms = steal_between(steal0, list(steals[-1][1]))
        if not lockstep:
            _split_by_host(fig, out / "ticks.csv", steals, params.dt_s)
        if fig.host_steal_ms >= STEAL_REPORT_MS:
            kind = "lockstep run" if lockstep else "run"
            print(f"  seed {seed}: the host took {fig.host_steal_ms:.0f} ms of CPU time from "
                  f"this machine during the {kind} (steal)", file=sys.stderr)
        fig.rss = samples
        return fig


def _split_by_host(fig: DemoFigures, tick_log: Path, steals: list[hostsplit.Sample],
                   dt_s: float) -> None:
    """Fill ``fig``'s quiet/stolen figures from the demo's tick log, up to the plant's last
    row in ``truth.csv`` (left NaN when the log or the steal readings are missing)."""
    if not tick_log.exists() or not steals or not steals[0][1]:
        return
    truth = tick_log.with_name("truth.csv")  # the plant's rows: its last frame ends the run
    t_end = None
    if truth.exists():
        t_plant = read_csv(truth).get("t_mono")
        if t_plant is not None and np.isfinite(t_plant).any():
            t_end = float(np.nanmax(t_plant))
    split = hostsplit.split_ticks(read_csv(tick_log), steals, dt_s, t_end=t_end)
    for key in SPLIT_FIGURES:
        setattr(fig, key, split.get(key, math.nan))


def _children(pid: int) -> list[int]:
    """PIDs of the children of process ``pid`` (the demo's plant process)."""
    with contextlib.suppress(OSError):
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
        return [int(p) for p in text.split()]
    return []


@contextlib.contextmanager
def busy_core(cpu: int) -> Iterator[None]:
    """A process spinning on ``cpu`` (the other core) for the duration."""
    code = ("import os, sys\n"
            f"os.sched_setaffinity(0, {{{cpu}}}) if {cpu} >= 0 else None\n"
            "while True: pass\n")
    proc = subprocess.Popen(code_command(code))
    try:
        time.sleep(0.5)
        yield
    finally:
        proc.kill()
        proc.wait()


def tick_cost(params: ControllerParams, ticks: int = 4000,
              interface: str = "swinghil", j1939: bool = False) -> Histogram:
    """One service tick on virtual time with telemetry handed to a real publisher [s], on
    the demo's bus (``swinghil``; python-can's ``virtual`` deep-copies every frame it sends,
    ~30 us a frame, which no real interface does). ``j1939``: with the controller's J1939
    node (its routes on the drain, its thread beside the tick), measured once it claimed."""
    codec_tx = Codec()
    ch = f"bench-tick-{os.getpid()}"
    clock = VirtualClock()
    hist = Histogram()
    with _telemetry() as tel:
        sidecars: tuple = ()
        if j1939:
            from hil.app.j1939 import j1939_sidecar

            cfg = ServiceConfig(j1939_enabled=True)
            sidecars = (j1939_sidecar(cfg, "bench", params.name),)
        else:
            cfg = ServiceConfig()
        running = build_service(ServiceSetup(params, "arc", cfg, lockstep=True,
                                             sidecars=sidecars),
                                input_bus(interface, ch), telemetry=tel, clock=clock)
        svc = running.service
        bus_tx = open_bus(interface, ch)
        if j1939:  # the claim holds after 250 ms: measure the node's steady state
            running.start()
            deadline = time.monotonic() + 5.0
            while svc.tx_hold is not None and time.monotonic() < deadline:
                svc.inputs.drain(svc.bus, clock.now())
                time.sleep(0.01)
        try:
            for k in range(ticks):
                if k % 4 == 0:
                    bus_tx.send(codec_tx.encode("OPERATOR_CMD",
                                                {"omega_input": 0.5, "enable": 1}))
                w = 0.5 * (1.0 - math.exp(-k * 0.005))
                bus_tx.send(codec_tx.encode("SWING_STATE", {"omega": w, "theta": 0.0}))
                bus_tx.send(codec_tx.encode("MOTOR_PRESSURES",
                                            {"p1": 80.0 + k % 7, "p2": 40.0, "Ps": 255.0}))
                bus_tx.send(codec_tx.encode("LINK_ANGLES",
                                            {"q1": 0.5 + 1e-4 * k, "q2": 2.0, "q3": 1.5}))
                while bus_tx.recv(0.0) is not None:
                    pass
                t0 = time.perf_counter()
                rec = svc.tick(clock.now())
                svc._finish_tick(rec, 0.0)
                if k >= 200:  # after the start-up
                    hist.add(time.perf_counter() - t0)
                clock.advance(params.dt_s)
        finally:
            running.close()
            bus_tx.shutdown()
    return hist


def _hist_us(h: Histogram) -> dict[str, float]:
    return {"p50": h.percentile(50) * 1e6, "p99": h.percentile(99) * 1e6, "max": h.max * 1e6,
            "count": h.count}


def _summary(values: list[float]) -> dict[str, float]:
    clean = [v for v in values if v == v]
    if not clean:
        return {"worst": math.nan, "median": math.nan}
    return {"median": statistics.median(clean), "min": min(clean), "max": max(clean)}


def run_bench(runs: int = 20, loaded_runs: int = 3, long_s: float = 600.0,
              params: ControllerParams | None = None,
              progress: Callable[[str], None] | None = None,
              j1939: bool = False) -> dict[str, Any]:
    """All four measurements; a JSON-able document with the per-run figures. ``j1939``:
    every demo and the tick with both sides as J1939 nodes."""
    p = params or load_controller_params()
    say = progress or (lambda _msg: None)
    doc: dict[str, Any] = {"machine": machine_info(), "goals": GOALS,
                           "started": time.strftime("%Y-%m-%dT%H:%M:%S"), "j1939": j1939}
    series: list[DemoFigures] = []
    for k in range(runs):
        say(f"demo {k + 1}/{runs} (real time, seed {k})")
        fig = demo_once(p, seed=k, j1939=j1939)
        say(f"demo {k + 1}/{runs} (lockstep, seed {k})")
        fig.rms_lockstep = demo_once(p, seed=k, lockstep=True, j1939=j1939).rms_e_w
        series.append(fig)
    doc["series"] = [_as_dict(f) for f in series]
    loaded: list[DemoFigures] = []
    plant_cpu, _ = demo_cpus()
    for k in range(loaded_runs):
        say(f"loaded demo {k + 1}/{loaded_runs} (a busy process on CPU {plant_cpu})")
        with busy_core(plant_cpu):
            loaded.append(demo_once(p, seed=k, j1939=j1939))
    doc["loaded"] = [_as_dict(f) for f in loaded]
    say("controller alone: 4000 ticks")
    steal0 = host_steal_ms()
    tick = tick_cost(p, j1939=j1939)
    doc["tick_us"] = {**_hist_us(tick), "host_steal_ms": steal_between(steal0, host_steal_ms())}
    say("controller alone: the floor (the tick's bare system calls, back to back and every "
        f"{p.dt_s * 1e3:g} ms)")
    doc["floor_us"] = {name: _hist_us(iofloor.io_floor(period_s=period))
                       for name, period in (("back_to_back", 0.0), ("periodic", p.dt_s))}
    if long_s > 0:
        say(f"long run: {long_s:g} s real time")
        lr = demo_once(p, seed=0, duration_s=long_s, sample_rss=True, j1939=j1939)
        after = [s for s in lr.rss if s[0] >= 60.0] or lr.rss
        growth = (max(s[1] for s in after) - min(s[1] for s in after)) if after else math.nan
        growth_p = (max(s[2] for s in after) - min(s[2] for s in after)) if after else math.nan
        doc["long"] = {**_as_dict(lr), "duration_s": long_s,
                       "rss_growth_mb_controller": growth, "rss_growth_mb_plant": growth_p}
    doc["figures"] = figures(doc)
    doc["host"] = attribution(doc["series"])
    return doc


def _as_dict(f: DemoFigures) -> dict[str, Any]:
    d = {k: getattr(f, k) for k in f.__dataclass_fields__ if k != "rss"}
    d["rms_vs_lockstep"] = f.rms_vs_lockstep
    d["rss_samples"] = len(f.rss)
    return d


def figures(doc: dict[str, Any]) -> dict[str, dict[str, float]]:
    """figure -> {worst, median} over the runs (worst = the side the goal cares about)."""
    out: dict[str, dict[str, float]] = {}
    s = doc.get("series", [])

    def over(key: str, rows: list[dict[str, Any]], worst_is_max: bool = True) -> None:
        vals = [float(r[key]) for r in rows if r.get(key) is not None]
        vals = [v for v in vals if v == v]  # NaN: not measured in that run
        if vals:
            out[key if rows is s else f"loaded_{key}"] = {
                "worst": max(vals) if worst_is_max else min(vals),
                "median": statistics.median(vals)}

    over("active_fraction", s, worst_is_max=False)
    for key in ("overruns", "plant_clock_slips", "safe_episodes", "lateness_p99_ms",
                "sample_to_command_p99_ms", "rms_vs_lockstep", "compute_p50_ms",
                "compute_p99_ms", "host_steal_ms", "quiet_lateness_p99_ms",
                "quiet_late_ticks", "stolen_late_ticks", "quiet_safe_entries",
                "stolen_safe_entries", "ticks_without_new_set", "sets_unused",
                "long_delay_switches", "loop_delay_estimate_p50_ms",
                "applied_after_sample_ms"):
        over(key, s)
    over("quiet_fraction", s, worst_is_max=False)
    loaded = doc.get("loaded", [])
    for key in ("safe_episodes", "lateness_p99_ms", "overruns", "host_steal_ms"):
        over(key, loaded)
    if "tick_us" in doc:
        out["tick_p50_us"] = {"worst": doc["tick_us"]["p50"], "median": doc["tick_us"]["p50"]}
        out["tick_p99_us"] = {"worst": doc["tick_us"]["p99"], "median": doc["tick_us"]["p99"]}
        st = doc["tick_us"].get("host_steal_ms")
        if st is not None:
            out["tick_host_steal_ms"] = {"worst": st, "median": st}
    for regime, fl in doc.get("floor_us", {}).items():
        for q in ("p50", "p99"):
            out[f"floor_{regime}_{q}_us"] = {"worst": fl[q], "median": fl[q]}
    if "long" in doc:
        lg = doc["long"]
        out["long_overruns"] = {"worst": lg["overruns"], "median": lg["overruns"]}
        for key in ("quiet_fraction", "quiet_late_ticks", "stolen_late_ticks",
                    "quiet_safe_entries", "stolen_safe_entries"):
            v = lg.get(key)
            if v is not None and v == v:
                out[f"long_{key}"] = {"worst": v, "median": v}
        if lg.get("host_steal_ms") is not None:
            out["long_host_steal_ms"] = {"worst": lg["host_steal_ms"],
                                         "median": lg["host_steal_ms"]}
        g = max(lg["rss_growth_mb_controller"], lg["rss_growth_mb_plant"])
        out["long_rss_growth_mb"] = {"worst": g, "median": g}
    return out


#: the goals every run of the demo series should meet (:func:`meets_every_goal`)
SERIES_GOALS = ("active_fraction", "overruns", "plant_clock_slips", "safe_episodes",
                "lateness_p99_ms", "sample_to_command_p99_ms", "rms_vs_lockstep")
#: a run in which no CPU lost more than this to the host counts as a quiet run [ms]
QUIET_RUN_MS = 40.0


def meets_every_goal(run: dict[str, Any]) -> bool:
    """True when one run of the series meets each of :data:`SERIES_GOALS`."""
    return all(meets(k, float(run.get(k, math.nan))) is True for k in SERIES_GOALS)


def missed_goals(run: dict[str, Any]) -> dict[str, float]:
    """The :data:`SERIES_GOALS` one run of the series missed, with its values (a figure not
    measured, NaN, counts as missed: a run cannot be shown to meet it)."""
    out: dict[str, float] = {}
    for k in SERIES_GOALS:
        v = float(run.get(k, math.nan))
        if meets(k, v) is not True:
            out[k] = v
    return out


def attribution(series: list[dict[str, Any]]) -> dict[str, Any]:
    """What of the series' misses follows the host: runs meeting every goal (all, and the
    quiet ones: < :data:`QUIET_RUN_MS` of steal), Spearman's rank correlation of each run's
    steal with its lateness p99, set -> VALVE_CMD p99 and RMS ratio, and the late ticks in
    quiet and in stolen intervals summed over the runs (hil/bench/hostsplit.py)."""
    steal = [float(r.get("host_steal_ms", math.nan)) for r in series]
    quiet = [r for r, st in zip(series, steal, strict=True) if st < QUIET_RUN_MS]

    def total(key: str) -> float:
        vals = [float(r.get(key, math.nan)) for r in series]
        vals = [v for v in vals if v == v]
        return float(sum(vals)) if vals else math.nan

    return {
        "runs": len(series),
        "runs_meeting_every_goal": sum(meets_every_goal(r) for r in series),
        "quiet_run_ms": QUIET_RUN_MS,
        "quiet_runs": len(quiet),
        "quiet_runs_meeting_every_goal": sum(meets_every_goal(r) for r in quiet),
        "spearman_steal": {k: hostsplit.spearman(steal, [float(r.get(k, math.nan))
                                                         for r in series])
                           for k in ("lateness_p99_ms", "sample_to_command_p99_ms",
                                     "rms_vs_lockstep")},
        "late_ticks_quiet": total("quiet_late_ticks"),
        "late_ticks_stolen": total("stolen_late_ticks"),
        "safe_entries_quiet": total("quiet_safe_entries"),
        "safe_entries_stolen": total("stolen_safe_entries"),
        # each run that missed a goal: its seed, the host's steal and the goals it missed
        "misses": [{"seed": r.get("seed"), "host_steal_ms": st, "missed": missed_goals(r)}
                   for r, st in zip(series, steal, strict=True) if not meets_every_goal(r)],
    }


def meets(name: str, value: float) -> bool | None:
    """Whether ``value`` meets the goal of ``name`` (None: no goal)."""
    goal = GOALS.get(name)
    if goal is None or value != value:
        return None
    op, target, _ = goal
    return value <= target if op == "<=" else value >= target

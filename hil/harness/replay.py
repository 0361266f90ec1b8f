"""Replay regression (openpilot's "process replay" for the swing controller): feed the input
frames of a controller's CAN log through the controller service in virtual time and compare
its VALVE_CMD currents with the recorded ones.

A controller's log (``hil controller --log FILE``) holds every frame the service *read*, in
the order it read them, and every frame it sent. Each VALVE_CMD closes one tick: the input
frames logged since the previous VALVE_CMD are what that tick drained, and the VALVE_CMD's
timestamp is the tick's time. :func:`replay` drives a fresh
:class:`~hil.service.service.ControllerService` on a :class:`~hil.rt.clock.VirtualClock` over a
:class:`ReplayBus` in lockstep with the log: before tick k the bus holds exactly the input
frames of tick k, the clock is set to tick k's recorded time (relative to the first frame),
one :meth:`~hil.service.service.ControllerService.tick` runs, and the VALVE_CMD it sends is decoded
and compared with the recorded one (both on the DBC's 0.02 mA grid). A trailing neutral
VALVE_CMD with no input before it is the service's stop command (``close()``); the replay
ends with ``close()`` as well.

The replay is **open-loop**: the inputs are the recorded ones (the plant's measurements as
the log has them), whatever the replayed controller commands; the plant does not answer the
new commands. So it says whether, and where, the commands moved, not whether a change is
better: judge that closed-loop with ``hil compare`` (both sets in one table) or ``hil
sweep``. A deliberate change of the controller or its parameters is expected to replay
DIFFERENT.

The result: max |Δi| per solenoid [mA] and the first tick beyond the tolerance (default one
LSB of the current signal, 0.02 mA), and with ``delta_csv`` the per-tick table
(:data:`DELTA_COLUMNS`), which :func:`plot_delta` draws.

A log recorded in lockstep replays exactly (every difference is a change in the controller
or the service); a real-time log replays its inputs faithfully but not its timing
(lateness, the sync wait and the loop-delay estimate used wall-clock arrival times), so
compare it with a looser tolerance.

:func:`make_reference` records the reference log the test suite replays
(``tests/data/paper-flat-ref.blf``): ``hil controller --lockstep --log`` and ``hil emulator
--lockstep`` as two processes on a ``swinghil`` bus, paper-flat, 10 s, with the default
parameter set (:data:`controller.params.DEFAULT_SET`); :func:`replay` uses the same default.
"""

from __future__ import annotations

import collections
import contextlib
import csv
import math
import os
import signal
import subprocess
import tempfile
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from controller.params import DEFAULT_SET
from hil.can import frames
from hil.can.codec import Codec
from hil.can.dbc import MessageSpec
from hil.can.logtap import MAX_SKEW_S, open_reader
from hil.common.child import hil_command
from hil.rt.clock import VirtualClock

#: the reference log the test suite replays
REFERENCE_LOG = Path(__file__).resolve().parents[2] / "tests" / "data" / "paper-flat-ref.blf"
#: one LSB of VALVE_CMD's current signals [mA] (the DBC's resolution)
CURRENT_LSB_MA = 0.02
SOLENOIDS = ("i_a", "i_b")
#: the columns of ``replay_delta.csv``, one row per replayed tick (the stop command last):
#: the tick index, its recorded time [s], the recorded and the replayed current of each
#: solenoid [mA] and their difference Δi = replayed − recorded [mA]
DELTA_COLUMNS = ("tick", "t_s", "recorded_i_a_mA", "recorded_i_b_mA", "replayed_i_a_mA",
                 "replayed_i_b_mA", "delta_i_a_mA", "delta_i_b_mA")
#: what a replay is and how to read it, printed under every result (docs/gateway.md,
#: "Replay regression")
OPEN_LOOP_NOTE = (
    "Open-loop replay: the recorded inputs (the plant's measurements as logged) were fed to "
    "the controller, and its valve commands compared with the recorded ones; the plant did "
    "not answer the new commands.")
READ_DIFFERENT = (
    "DIFFERENT is expected when the controller, its parameters or the service changed on "
    "purpose: replay_delta.csv and its plot show where the commands moved, not whether the "
    "change is better. "
    "Judge a change closed-loop with hil compare --params OLD --params NEW (one table, a "
    "verdict per row) or hil sweep.")
READ_PASS = ("PASS: the controller commands what it did when the log was recorded (a change "
             "meant to leave it alone, a refactoring, did).")


class ReplayError(ValueError):
    """A log that cannot be replayed (message names the file and why)."""

    user_error = True


@dataclass
class LoggedTick:
    """One tick as the log has it: the input frames it drained, its time and its output."""

    t: float  #: the VALVE_CMD's timestamp relative to the log's first frame [s]
    inputs: list[can.Message]
    valve: dict[str, float]  #: i_a, i_b [mA], enable of the recorded VALVE_CMD


@dataclass
class ReplayLog:
    """A controller log split into ticks."""

    path: Path
    ticks: list[LoggedTick]
    stop: LoggedTick | None  #: the stop command (close()), if the log ends with one
    frames: int  #: frames in the file
    other: int  #: frames that are neither inputs nor VALVE_CMD / CTRL_STATUS
    trailing_inputs: int  #: input frames after the last VALVE_CMD (no tick used them)


@dataclass
class ReplayResult:
    """What a replay found (currents in mA, times in s)."""

    log: ReplayLog
    controller: str
    params: str
    tolerance_mA: float
    replayed: int = 0  #: ticks replayed
    max_abs_di: dict[str, float] = field(default_factory=lambda: dict.fromkeys(SOLENOIDS, 0.0))
    #: solenoid -> (tick index, time, recorded, replayed) of the first difference beyond tol
    first_diff: dict[str, tuple[int, float, float, float] | None] = field(
        default_factory=lambda: dict.fromkeys(SOLENOIDS))
    enable_mismatches: int = 0  #: ticks whose enable bit differs
    first_enable_mismatch: int | None = None
    wall_s: float = 0.0
    delta_csv: Path | None = None  #: the per-tick table, when one was written

    @property
    def ok(self) -> bool:
        """Every tick within the tolerance and the same enable bit."""
        return all(v is None for v in self.first_diff.values()) and not self.enable_mismatches

    def as_dict(self) -> dict[str, Any]:
        return {
            "log": str(self.log.path), "controller": self.controller, "params": self.params,
            "ticks_recorded": len(self.log.ticks), "ticks_replayed": self.replayed,
            "tolerance_mA": self.tolerance_mA, "max_abs_di_mA": self.max_abs_di,
            "first_diff": {k: (None if v is None else {"tick": v[0], "t_s": v[1],
                                                       "recorded_mA": v[2],
                                                       "replayed_mA": v[3]})
                           for k, v in self.first_diff.items()},
            "enable_mismatches": self.enable_mismatches,
            "first_enable_mismatch": self.first_enable_mismatch,
            "stop_command": self.log.stop is not None, "ok": self.ok,
            "wall_s": round(self.wall_s, 3), "open_loop": True,
            "delta_csv": None if self.delta_csv is None else str(self.delta_csv),
        }


def _physical(spec: MessageSpec, data: bytes) -> dict[str, float]:
    """A frame's data signals without any E2E check (the log is what it is)."""
    raw = spec.unpack(bytes(data))
    return {s.name: s.to_phys(raw[s.name]) for s in spec.signals}


def read_controller_log(path: Path | str, codec: Codec | None = None) -> ReplayLog:
    """Split a controller's CAN log into ticks (module docstring).

    Only a whole, ordered log is accepted: a file its format shows to be incomplete
    (:func:`~hil.can.logtap.log_defect`: a BLF shorter than its header says, an ASC without
    its closing line, a cut last line), time going backwards (a VALVE_CMD earlier than the
    one before it, or any frame more than :data:`~hil.can.logtap.MAX_SKEW_S` earlier than the
    latest one: a real-time log keeps a received frame's own timestamp, which may lag a
    little behind the frame sent before it), or a log that does not end with the
    controller's stop command (cut short, or the controller was killed) is a
    :class:`ReplayError` naming the file; never a verdict over part of a run."""
    codec = codec or Codec()
    path = Path(path)
    input_ids = {codec.frame_id(n) for n in frames.INPUTS}
    valve_spec = codec.db.spec("VALVE_CMD")
    status_id = codec.frame_id("CTRL_STATUS")
    ticks: list[LoggedTick] = []
    pending: list[can.Message] = []
    t0: float | None = None
    latest = prev_valve = -math.inf
    n = other = 0
    reader = open_reader(path, complete=True)
    try:
        for msg in reader:
            n += 1
            ts = float(msg.timestamp)
            if t0 is None:
                t0 = ts
            fid = msg.arbitration_id
            is_valve = msg.is_extended_id and fid == valve_spec.frame_id
            if ts < latest - MAX_SKEW_S or (is_valve and ts < prev_valve):
                before = prev_valve if is_valve and ts < prev_valve else latest
                raise ReplayError(
                    f"{path}: time goes backwards at frame {n} (t = {ts - t0:.6f} s after "
                    f"{before - t0:.6f} s): frames out of order, not a log as the controller "
                    "wrote it")
            latest = max(latest, ts)
            if msg.is_extended_id and fid in input_ids:
                pending.append(msg)
            elif is_valve:
                if len(msg.data) != valve_spec.length:
                    raise ReplayError(f"{path}: a VALVE_CMD frame of {len(msg.data)} bytes "
                                      f"(frame {n}); not a log of this DBC's controller?")
                prev_valve = ts
                ticks.append(LoggedTick(ts - t0, pending, _physical(valve_spec, msg.data)))
                pending = []
            elif not (msg.is_extended_id and fid == status_id):
                other += 1
    except ReplayError:
        raise
    except Exception as exc:  # noqa: BLE001 - python-can readers raise many kinds
        raise ReplayError(f"{path}: cannot read frame {n + 1}: {exc or type(exc).__name__}"
                          ) from None
    finally:
        stop = getattr(reader, "stop", None)
        if stop is not None:
            stop()
    if not ticks:
        raise ReplayError(f"{path}: no VALVE_CMD frame in {n} frames: not a controller log "
                          "(record one with hil controller --log FILE)")
    stop_tick = None
    last = ticks[-1]
    if not last.inputs and not last.valve.get("enable", 1) and len(ticks) > 1:
        stop_tick = ticks.pop()
    else:
        raise ReplayError(
            f"{path}: ends after {len(ticks)} ticks (t = {last.t:.3f} s) without the "
            "controller's stop command (the neutral VALVE_CMD it sends when it stops): the "
            "log is cut short or the controller was killed; record the run again (a verdict "
            "over part of a run would be wrong)")
    return ReplayLog(path, ticks, stop_tick, n, other, len(pending))


class ReplayBus(can.BusABC):
    """A bus that hands out the frames it is given (never blocks) and keeps what is sent."""

    def __init__(self, **kwargs: Any) -> None:
        self.queue: collections.deque[can.Message] = collections.deque()
        self.sent: list[can.Message] = []
        self.channel_info = "replay"
        super().__init__(channel="replay", **kwargs)

    def feed(self, msgs: Iterable[can.Message]) -> None:
        self.queue.extend(msgs)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return (self.queue.popleft() if self.queue else None), False

    def take_sent(self) -> list[can.Message]:
        out, self.sent = self.sent, []
        return out


def replay(path: Path | str, controller: str = "arc", params: str = DEFAULT_SET,
           tolerance_mA: float = CURRENT_LSB_MA, config: Any = None,
           dbc: Path | None = None, delta_csv: Path | None = None) -> ReplayResult:
    """Replay ``path`` through a fresh service (module docstring); ``config`` is the
    :class:`~hil.service.service.ServiceConfig` (default: the shipped service.toml).
    ``delta_csv``: write the per-tick recorded and replayed currents there
    (:data:`DELTA_COLUMNS`; streamed as the replay goes, written atomically)."""
    wall0 = time.perf_counter()
    logged = read_controller_log(path, Codec(dbc))  # a log without a verdict writes nothing
    with contextlib.ExitStack() as files:
        sink = None
        if delta_csv is not None:
            from hil.common.outputs import atomic_write

            Path(delta_csv).parent.mkdir(parents=True, exist_ok=True)
            fh = files.enter_context(atomic_write(Path(delta_csv), "w", newline=""))
            sink = csv.writer(fh)
            sink.writerow(DELTA_COLUMNS)
        result = _replay(logged, controller, params, tolerance_mA, config, dbc, sink, wall0)
    result.delta_csv = None if delta_csv is None else Path(delta_csv)
    return result


def _replay(logged: ReplayLog, controller: str, params: str, tolerance_mA: float, config: Any,
            dbc: Path | None, sink: Any, wall0: float) -> ReplayResult:
    """:func:`replay` of the log read; ``sink``: a csv writer for the per-tick rows (or
    None); ``wall0``: when the replay began (perf_counter) [s]."""
    from controller.params import load_controller_params
    from hil.app import ServiceSetup, build_service
    from hil.service.config import load_service_config

    p = load_controller_params(params)
    cfg = config if config is not None else load_service_config()
    bus = ReplayBus()
    clock = VirtualClock()
    running = build_service(ServiceSetup(p, controller, cfg, dbc=dbc, lockstep=True), bus,
                            clock=clock)
    svc, codec = running.service, running.codec
    valve_spec = codec.db.spec("VALVE_CMD")
    from controller.params import set_file

    # a file is named by its path as well: one based on a shipped set may keep that set's name
    shown = p.name if set_file(str(params)) is not None else f"{params} (set {p.name})"
    result = ReplayResult(logged, controller, shown, tolerance_mA)
    eps = 1e-9  # float noise of the decoded grid values

    def compare(k: int, tick: LoggedTick) -> None:
        sent = [m for m in bus.take_sent() if m.arbitration_id == valve_spec.frame_id]
        if not sent:
            raise ReplayError(f"{logged.path}: tick {k}: the replayed service sent no VALVE_CMD")
        got = _physical(valve_spec, sent[-1].data)
        if sink is not None:
            rec, rep = [tick.valve[s] for s in SOLENOIDS], [got[s] for s in SOLENOIDS]
            sink.writerow([k, f"{tick.t:.6f}", *(f"{x:.2f}" for x in (*rec, *rep)),
                           *(f"{b - a:.2f}" for a, b in zip(rec, rep, strict=True))])
        for s in SOLENOIDS:
            d = abs(got[s] - tick.valve[s])
            result.max_abs_di[s] = max(result.max_abs_di[s], d)
            if d > tolerance_mA + eps and result.first_diff[s] is None:
                result.first_diff[s] = (k, tick.t, tick.valve[s], got[s])
        if int(got.get("enable", 1)) != int(tick.valve.get("enable", 1)):
            result.enable_mismatches += 1
            if result.first_enable_mismatch is None:
                result.first_enable_mismatch = k

    svc.start()
    for k, tick in enumerate(logged.ticks):
        bus.feed(tick.inputs)
        clock.set(tick.t)
        svc.tick(clock.now())
        compare(k, tick)
        result.replayed += 1
    if logged.stop is not None:
        clock.set(logged.stop.t)
        svc.close()  # the recorded stop: its neutral command is compared too
        compare(len(logged.ticks), logged.stop)
    bus.shutdown()
    result.wall_s = time.perf_counter() - wall0
    return result


def format_result(r: ReplayResult) -> str:
    """The comparison as a small text table."""
    lines = [f"replay {r.log.path}: {r.replayed} ticks (log: {len(r.log.ticks)} ticks, "
             f"{r.log.frames} frames{', stop command' if r.log.stop else ''}), controller "
             f"{r.controller}, params {r.params}, {r.wall_s:.2f} s",
             f"{'solenoid':<9} {'max |Δi| [mA]':>14}  first tick beyond {r.tolerance_mA:g} mA"]
    for s in SOLENOIDS:
        fd = r.first_diff[s]
        where = "—" if fd is None else (f"tick {fd[0]} (t = {fd[1]:.3f} s): recorded "
                                        f"{fd[2]:.2f}, replayed {fd[3]:.2f}")
        lines.append(f"{s:<9} {r.max_abs_di[s]:>14.3f}  {where}")
    if r.enable_mismatches:
        lines.append(f"enable bit differs in {r.enable_mismatches} tick(s), first at tick "
                     f"{r.first_enable_mismatch}")
    if r.log.trailing_inputs:
        lines.append(f"({r.log.trailing_inputs} input frame(s) after the last VALVE_CMD: "
                     "no tick used them)")
    lines.append("result: " + ("PASS (within the tolerance)" if r.ok else
                               "DIFFERENT (beyond the tolerance)"))
    lines += ["", OPEN_LOOP_NOTE, READ_PASS if r.ok else READ_DIFFERENT]
    return "\n".join(lines)


def read_delta(path: Path) -> dict[str, Any]:
    """The columns of a ``replay_delta.csv`` as float arrays (:data:`DELTA_COLUMNS`)."""
    import numpy as np

    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    return {name: data[:, k] for k, name in enumerate(DELTA_COLUMNS)}


def plot_delta(delta_csv: Path, out_path: Path, title: str) -> Path:
    """``replay_currents.png``: the recorded and the replayed current of each solenoid
    against t [mA], and Δi below (matplotlib imported here, after the replay: the command
    itself stays lean, and a core install without it still replays)."""
    from hil.runs.plots import plot_replay

    return plot_replay(read_delta(delta_csv), out_path, title)


def _hil(*args: str) -> list[str]:
    return hil_command(*args)


def make_reference(out: Path = REFERENCE_LOG, scenario: str = "paper-flat",
                   sensors: str = "realistic", controller: str = "arc",
                   params: str = DEFAULT_SET, timeout_s: float = 300.0) -> dict[str, Any]:
    """Record a reference log: controller and emulator in lockstep as two processes on a
    ``swinghil`` bus of their own (module docstring). Returns a summary."""
    out = Path(out)
    with tempfile.TemporaryDirectory(prefix="swing-hil-ref-") as tmp:
        env = dict(os.environ, SWINGHIL_BUS_DIR=str(Path(tmp) / "bus"), PYTHONUNBUFFERED="1")
        channel = "reference"
        part = Path(tmp) / f"ref{out.suffix}"
        ctrl_log = Path(tmp) / "controller.log"
        with ctrl_log.open("w") as clog:
            ctrl = subprocess.Popen(
                _hil("controller", "--interface", "swinghil", "--channel", channel,
                     "--lockstep", "--idle-timeout", "120", "--no-telemetry", "--controller",
                     controller, "--params", params, "--log", str(part)),
                stdout=clog, stderr=subprocess.STDOUT, env=env)
            try:
                deadline = time.monotonic() + 60
                while "mode=lockstep" not in ctrl_log.read_text():
                    if ctrl.poll() is not None or time.monotonic() > deadline:
                        raise ReplayError("the controller did not start: "
                                          + ctrl_log.read_text()[-500:])
                    time.sleep(0.1)
                time.sleep(0.5)
                emu = subprocess.run(
                    _hil("emulator", "--interface", "swinghil", "--channel", channel,
                         "--lockstep", "--scenario", scenario, "--sensors", sensors,
                         "--out", str(Path(tmp) / "truth.csv")),
                    capture_output=True, text=True, env=env, timeout=timeout_s)
                if emu.returncode != 0:
                    raise ReplayError(f"the emulator failed: {emu.stderr[-300:]}; the "
                                      f"controller said: {ctrl_log.read_text()[-600:]}")
                time.sleep(0.3)
                ctrl.send_signal(signal.SIGTERM)  # neutral valve + final status, logged
                rc = ctrl.wait(timeout=60)
                if rc != 0:
                    raise ReplayError("the controller failed: " + ctrl_log.read_text()[-500:])
            finally:
                if ctrl.poll() is None:
                    ctrl.kill()
                    ctrl.wait()
        install_log(part, out)
    logged = read_controller_log(out)
    return {"path": str(out), "ticks": len(logged.ticks), "frames": logged.frames,
            "bytes": out.stat().st_size, "scenario": scenario, "sensors": sensors}


def install_log(src: Path, out: Path) -> Path:
    """Copy the finished log ``src`` to ``out`` atomically (a temporary file beside ``out``,
    renamed when whole: ``src`` may be on another file system, where a rename fails); a
    failed write (a full disk) is a :class:`ReplayError` naming ``out``, which is then left
    as it was."""
    import shutil

    from hil.common.outputs import atomic_write

    try:
        with atomic_write(out, "wb") as dst, Path(src).open("rb") as fh:
            shutil.copyfileobj(fh, dst)
    except OSError as exc:
        raise ReplayError(f"LOG {out}: cannot write the new log: {exc.strerror or exc}; "
                          "the old one is left as it was") from None
    return out


def tolerance_ok(value: float) -> bool:
    """A usable tolerance [mA]: finite and >= 0."""
    return math.isfinite(value) and value >= 0.0


__all__: Sequence[str] = ("DELTA_COLUMNS", "REFERENCE_LOG", "ReplayBus", "ReplayError",
                          "ReplayResult", "format_result", "make_reference", "plot_delta",
                          "read_controller_log", "read_delta", "replay")

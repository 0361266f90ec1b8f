"""The controller and the plant emulator as two processes on a real SocketCAN vcan0.

Run: ``tools/vcan-vm --timeout 1500 -- python -m pytest -m vcan tests/vcan -q
-p no:hypothesispytest`` (or directly on a Linux host with vcan0 and can-utils).

Two runs, each ``candump -L vcan0`` (can-utils) recording the whole bus to a log:

* **lockstep** (``test_lockstep_loop_tracks``): ``hil controller --lockstep`` and ``hil emulator
  --lockstep`` on the full ``paper-flat`` scenario, ideal sensors. Bound as the python-can-remote
  test (tests/integration/test_two_processes.py): RMS e_w <= 3.0e-4 rad/s, no relief valve
  opening, > 99 % of ticks ACTIVE; the emulator exits 0 at the scenario's end, the controller
  exits 0 on SIGTERM and its last VALVE_CMD on the wire is neutral.
* **real time** (the module fixture ``realtime_run``, checked by the other tests): controller,
  then emulator (``--sensors ideal``; on a host nice 10 so the device under test, the
  controller, gets the CPU first; in the VM set up as on a deployed gateway: the controller's
  ``[realtime]`` settings put its tick thread on CPU 1 with SCHED_FIFO priority 50 and its other
  threads with it, the emulator (not niced) and candump run on CPU 0); mid-run the test floods
  foreign identifiers with ``cansend`` (item 5), injects MOTOR_PRESSURES frames with a corrupted
  payload (bad CRC) and repeated copies of a recent LINK_ANGLES frame (stale counter) (item 3);
  near the scenario's end it SIGKILLs the emulator (item 4), then SIGTERMs the controller. The
  log is decoded by cantools (its candump reader and decoder, in the test process:
  tests/vcan/helpers.py), CRCs are checked with the bitwise CRC-8/J1850 of tests/vcan/helpers.py
  and the E2EDataIDs read from the DBC by cantools (item 2).

Why the real-time run uses a VM fault policy (``stale_cycles = VM_STALE_CYCLES`` = 1000, i.e. 5
s for the 5 ms inputs, the largest the settings file accepts; its fault reaction time is far
beyond the 250 ms safety limit, so the VM's controller runs with the test-bench switch
``--test-slow-fault-reaction``, and the run checks its WARNING and its CTRL_STATUS bit
``test_slow_fault_reaction``; on a host neither): under qemu's software emulation
the emulator runs ~5-6x slower than real time (measured: 8 s of plant in ~64 s wall; numpy and
syscalls are 30-90x slower than on the host, a frame send ~3 ms), so sensor frames arrive every
~21-27 ms (median) with gaps up to ~0.6 s (p99 ~0.2 s) instead of every 5 ms. With the default
policy (stale after 3 cycles = 15 ms) the controller is SAFE all the time (seen: ACTIVE for 26
ms, then SAFE to the end); with 40 cycles (200 ms) it still dropped to SAFE a dozen times. The
VM config only scales the stale limit; everything else is the shipped policy. 200 cycles (1 s)
was the limit until 2026-12-20: it failed CI twice in a day (ACTIVE 0.42 and 0.66 of the run)
when the build machine was busier. Measured with one busy process on the host beside the VM:
the emulator's second sensor set left 2.8 s after its first (its truth file's t_mono column),
so the controller went SAFE one second after INIT -> ACTIVE and, by the policy, stayed SAFE
until the operator command returned to neutral. The emulator alone in the VM keeps its 5 ms
period (median 5.5 ms, first gap 91 ms): the gaps come from sharing the emulated CPUs with the
controller, candump and pytest (with the controller running, the same stall follows the first
set every time: 2.8 and 2.4 s in two runs beside a busy host process, where the 3 s limit kept
the run ACTIVE throughout; the kernel dropped no frame, /proc/net/softnet_stat). On 2026-12-21,
with the host taking up to 3 s per 10 s of CPU time from the build machine (docs/realtime.md,
the host's CPU steal), the same stall reached 3.3 s on every sensor message at once and failed a
fresh-clone CI at the 3 s limit: hence 5 s. _safe_report prints every state change and the
largest wire gap of each sensor message before a failing assertion, so the cause shows in the
CI log, with the kernel's receive-backlog drops. Beside a busy host process the run still fails
on the controller's VALVE_CMD period (median 11 ms, 54 % overruns): the VM needs both host
cores. On a host with vcan0 (not in the VM) the default policy (3 cycles) and the strict bounds
are used. Measured 2026-12-19 (numba kernels on, the controller's helper threads pinned with
its tick thread): SWING_STATE every 10 ms (median), largest gap 0.41 s; 4.7 % of the ticks
overran (a tick costs ~20x the host's: drain, encode and send are system calls and bytecode).
Before the helpers were pinned, they ran at SCHED_FIFO 5 on CPU 0 and held the emulator back:
gaps up to 1.6 s (SAFE mid-swing) and 44 % overruns.

Bounds of the real-time run (behaviour, not timing):

* ACTIVE in > 90 % of the ticks from the first ACTIVE to the kill;
* RMS of the controller's measured tracking error ``e_w_meas`` (ideal sensors: the true error up
  to the DBC's 1e-4 rad/s resolution; the truth file is lost with the SIGKILL) <= 1e-3 rad/s on
  a real host (as the python-can-remote test); in the VM <= VM_RMS_FRACTION = 0.6 of the RMS of
  omega_d itself over the same ticks. The VM figure is not tracking quality (the lockstep test
  bounds that at 3e-4): the controller ticks at 200 Hz wall while the plant's clock runs 2-5x
  slow, so its trajectory (eq. 7) runs ahead of the plant and the error grows with the speed
  ratio (measured 1.9e-2 and 6.0e-2 rad/s when the plant ran ~5x slow, 0.162 = 0.41 of omega_d's
  RMS 0.397 when it ran ~2.4x slow: the faster plant follows a trajectory demanding 2.4x its
  acceleration limit, and the long-delay gains are on throughout, sets arriving every ~10 ms).
  The bound only catches a loop that does not track at all: with the valve shut omega stays near
  0 (ratio 1), with the sign flipped it runs away (ratio > 1). With it: the swing reaches >= 0.4
  rad/s and has stopped 3 s of plant time after the command returned to 0: the last measured
  omega below 0.05 rad/s on a host; in the VM the mean |omega| of the last 30 distinct samples
  before the kill below STOPPED_BOUND = 0.1 rad/s (there the loop samples the slow plant every
  ~15 ms of its time, three times the delay the w_p = 1e-8 loop is tuned for, and may end in a
  small limit cycle: measured last sample 0.063 rad/s, max |e| 0.14);
* emulator SIGKILL -> the first neutral VALVE_CMD (enable 0, i_a = i_b = 0) after at most
  stale_cycles + 1 enabled VALVE_CMDs (controller ticks; + KILL_LAG_TICKS = 60 in the VM for
  the controller's receive lag) after the last sensor frame on the wire, then only neutral
  ones, SAFE with a *_stale bit in every CTRL_STATUS after it (measured in the VM: 176, 195,
  226 and 230 ticks, 0.90-1.18 s wall, with the 1 s limit: the receive thread shares the GIL
  with the SCHED_FIFO tick thread, a decode costs ~0.7 ms there, and the newest frame's
  receive time trails candump's stamp by up to ~0.2 s; on a host with the default 3 cycles
  the bound is 4 ticks, as in tests/test_service.py);
* injection: the 3 bad-CRC frames are exactly the controller's ``rejected crc`` (log and
  CTRL_STATUS rej_crc); of the stale copies, at least DUPLICATE_BURST - 1 are counter
  rejects. The single ``cansend`` copy is usually accepted in the VM, *by design*: the codec
  re-syncs a message's counter after a gap of > 3 cycles (15 ms), and in the VM every gap is
  longer; the back-to-back burst (can-utils ``cangen`` with the copied payload) is rejected;
* cycle times: the controller's frames (VALVE_CMD, CTRL_STATUS) median period within +-20 %
  of GenMsgCycleTime on candump's wall clock (CTRL_STATUS only between frames whose state and
  fault bits did not change, since a change sends one at once; measured 5.09 ms and 53 ms).
  A tick costs ~40x more in the VM than on the host (host ~0.05 ms, VM p50 2.2 ms, p90 4.6 ms
  pinned); unpinned, sharing both vCPUs with the emulator and candump, it was p50 3.9 ms,
  p90 8.7 ms, 18 % of the deadlines overran and VALVE_CMD's median period was 6.2 ms (the CI
  failure that brought the pinning in); pinned: 3 % overruns.
  The emulator's frames: on a real host the same +-20 %; in the VM (its clock runs slow)
  their schedule in the emulator's own time base (one SWING_STATE, MOTOR_PRESSURES,
  LINK_ANGLES set per 5 ms step, OPERATOR_CMD every 20/5 = 4th step, on the wire); the
  wall-clock medians are printed (measured ~21 ms and ~96 ms).

VM wall times (tools/vcan-vm, 2-core shared build machine, software emulation): boot ~30 s,
pytest start ~20 s, lockstep test ~110 s (full 10 s paper-flat: emulator start + 2001 lockstep
periods ~75 s), real-time fixture: a ~105 s run, then cantools decodes its ~14k candump
lines in the test process (its command line took another ~50 s, most of it its start-up),
smoke tests < 1 s.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import signal
import subprocess
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cantools
import numpy as np
import pytest

from controller.params import DEFAULT_SET
from hil.runs.join import join_run, read_csv
from tests.vcan.helpers import (
    DBC_PATH,
    IN_VM,
    LogFrame,
    can_utils,
    cantools_decode,
    count_in_file,
    crc8_sae_j1850,
    crc_ok,
    dbc_messages,
    final_counters,
    hil,
    kill_all,
    read_candump,
    start,
    stop,
    wait_for_text,
)

pytestmark = pytest.mark.vcan

CHANNEL = "vcan0"
MESSAGES = dbc_messages()
SENSOR_SET = ("SWING_STATE", "MOTOR_PRESSURES", "LINK_ANGLES")
INPUTS = (*SENSOR_SET, "OPERATOR_CMD")
OUTPUTS = ("VALVE_CMD", "CTRL_STATUS")
PERIOD_S = MESSAGES["SWING_STATE"].cycle_ms / 1000.0

START_TIMEOUT_S = 300.0  # a hil process start takes 20-40 s in the VM; this is a hang guard
LOCKSTEP_TIMEOUT_S = 1200.0
REALTIME_RUN_TIMEOUT_S = 900.0
VM_STALE_CYCLES = 1000.0  # real-time run in the VM: 5 s for the 5 ms inputs (module doc)
STALE_CYCLES = VM_STALE_CYCLES if IN_VM else 3.0
#: the VM's stale limit is beyond the fault reaction limit: only with the test-bench switch
SLOW_SWITCH = ["--test-slow-fault-reaction"] if IN_VM else []
REALTIME_RMS_BOUND = 1.0e-3  # rad/s, on a host (module doc)
VM_RMS_FRACTION = 0.6  # in the VM: of the RMS of omega_d (module doc)
CYCLE_TOLERANCE = 0.20
INJECT_AT_SIM_S = 2.0  # plant time of the injections (counted from SWING_STATE on the wire)
KILL_AT_SIM_S = 8.0  # plant time when the emulator is SIGKILLed
# VM only, as on a deployed gateway: the controller's tick thread SCHED_FIFO on CPU 1, the
# emulator on CPU 0; candump (the outside observer) unpinned, see candump_cmd (module doc)
PIN = IN_VM and (os.cpu_count() or 1) >= 2
REALTIME_SECTION = "[realtime]\npriority = 50\ncpu = 1\n" if PIN else ""
OTHERS_CPUS = {0} if PIN else None
# pinned, the controller owns CPU 1 (tick thread and, since its helpers are pinned with it,
# the whole process); a niced emulator would only lose CPU 0 to pytest and cansend
EMULATOR_NICE = 0 if PIN else 10


def candump_cmd(tools: dict[str, str]) -> list[str]:
    """candump logging the whole bus; in the VM (root) with a 4 MiB socket receive buffer
    (-r, SO_RCVBUFFORCE) so a cangen burst cannot overflow it while candump waits for a CPU.
    Not elsewhere: without root candump prints its fallback notice into the log."""
    return [tools["candump"], "-L", *(["-r", str(4 << 20)] if IN_VM else []), CHANNEL]
KILL_LAG_TICKS = 60  # VM only: 300 ms of receive lag behind candump's stamp (module doc)
STOPPED_BOUND = 0.1  # VM only: mean |omega| [rad/s] of the last 30 samples (module doc)
AFTER_KILL_WAIT_S = 10.0 if IN_VM else 1.0  # let the controller see the inputs go stale

# item 5: identifiers the controller never subscribed to (29-bit, one bit away, 11-bit)
FOREIGN_FRAMES = (
    "18FEF100#0102030405060708",  # J1939 CCVS-like 29-bit id, not in the DBC
    f"{MESSAGES['SWING_STATE'].frame_id ^ 0x1:08X}#00112233445566",  # SWING_STATE id, 1 bit off
    f"{MESSAGES['OPERATOR_CMD'].frame_id ^ 0x100:08X}#00000000",  # OPERATOR_CMD id, 1 bit off
    f"{MESSAGES['SWING_STATE'].frame_id & 0x7FF:03X}#0011223344556677",  # 11-bit, same low bits
    "7FF#00",
    "1FFFFFFF#DEADBEEF",
)
FOREIGN_REPEAT = 3
BAD_CRC_FRAMES = 3
DUPLICATE_BURST = 5


def _frame_str(f: LogFrame) -> str:
    return f"{f.can_id:08X}#{f.data.hex().upper()}" if f.extended else (
        f"{f.can_id:03X}#{f.data.hex().upper()}")


def _by_name(frames: list[LogFrame], name: str) -> list[LogFrame]:
    return [f for f in frames if f.name == name]


def _is_neutral(f: LogFrame) -> bool:
    s = f.signals
    return s["enable"] == 0 and s["i_a"] == 0.0 and s["i_b"] == 0.0


# ====================================================================== lockstep
def test_lockstep_loop_tracks(tmp_path: Path) -> None:
    tools = can_utils()
    log = tmp_path / "lockstep.log"
    procs: list[subprocess.Popen] = []
    try:
        dump = start(candump_cmd(tools), log)
        procs.append(dump)
        ctrl = hil("controller", "--interface", "socketcan", "--channel", CHANNEL, "--lockstep",
                   "--record", str(tmp_path / "ticks.csv"), "--no-telemetry",
                   log=tmp_path / "controller.log")
        procs.append(ctrl)
        wait_for_text(tmp_path / "controller.log", "mode=lockstep", ctrl, START_TIMEOUT_S)
        t0 = time.monotonic()
        emu = hil("emulator", "--interface", "socketcan", "--channel", CHANNEL, "--lockstep",
                  "--scenario", "paper-flat", "--sensors", "ideal",
                  "--out", str(tmp_path / "truth.csv"), log=tmp_path / "emulator.log")
        procs.append(emu)
        assert emu.wait(timeout=LOCKSTEP_TIMEOUT_S) == 0, (
            (tmp_path / "emulator.log").read_text()[-3000:])
        emu_wall = time.monotonic() - t0
        time.sleep(0.5)
        assert stop(ctrl) == 0, (tmp_path / "controller.log").read_text()[-3000:]
        time.sleep(0.5)
        stop(dump)
    finally:
        kill_all(procs)
    ctrl_log = (tmp_path / "controller.log").read_text()
    assert "signal SIGTERM" in ctrl_log and "stopped state=" in ctrl_log

    summary = json.loads((tmp_path / "truth.json").read_text())
    assert summary["stopped_early"] is False and summary["sim_s"] == pytest.approx(10.0)
    run = join_run(read_csv(tmp_path / "ticks.csv"), read_csv(tmp_path / "truth.csv"), True,
                   summary["relief_open_s"], "paper-flat", "arc", DEFAULT_SET)
    m = run.metrics
    print(f"lockstep on vcan0: RMS e_w {m['rms_e_w']:.3e} rad/s, active "
          f"{m['active_fraction']:.4f}, emulator start+run {emu_wall:.0f} s wall")
    assert m["rms_e_w"] <= 3.0e-4, m
    assert m["relief_open_s"] == 0.0
    assert m["active_fraction"] > 0.99, m

    # the wire, read by candump and decoded by cantools' library (not hil.can.codec)
    frames = read_candump(log)
    db = cantools.database.load_file(str(DBC_PATH))
    valve = [f for f in frames if f.can_id == MESSAGES["VALVE_CMD"].frame_id]
    assert len(valve) >= 2001
    for f in frames:
        msg = next((mm for mm in MESSAGES.values() if mm.frame_id == f.can_id), None)
        assert msg is not None, f.line  # nobody else on the bus
        assert crc_ok(msg, f.data), f.line
    last = db.decode_message(MESSAGES["VALVE_CMD"].frame_id, valve[-1].data,
                             decode_choices=False)
    assert last["enable"] == 0 and last["i_a"] == 0.0 and last["i_b"] == 0.0, last
    assert any(db.decode_message(f.can_id, f.data)["i_a"] > 0 for f in valve[:2000])


# ====================================================================== real time
@dataclass
class RealtimeRun:
    tmp: Path
    frames: list[LogFrame]  #: the candump log, decoded by the cantools CLI
    ticks: dict[str, np.ndarray]
    controller_log: str
    controller_rc: int
    injected_bad_crc: list[str]
    injected_dup: str
    inject_window: tuple[float, float]  #: wall clock (candump's epoch time) [s]
    kill_time: float  #: wall clock of the SIGKILL [s]
    kernel_filters: list[tuple[str, int, int, int]]  #: (device, can_id, can_mask, matches)
    walls: dict[str, float] = field(default_factory=dict)


def _read_kernel_filters() -> list[tuple[str, int, int, int]]:
    """Every single-id/filter receiver of the CAN core (/proc/net/can/rcvlist_fil, _eff)."""
    out = []
    for name in ("rcvlist_fil", "rcvlist_eff", "rcvlist_sff"):
        path = Path("/proc/net/can") / name
        if not path.exists():
            continue
        for line in path.read_text().splitlines():
            parts = line.split()
            if len(parts) >= 7 and parts[0] == CHANNEL and parts[-1] == "raw":
                try:
                    out.append((parts[0], int(parts[1], 16), int(parts[2], 16), int(parts[5])))
                except ValueError:
                    continue
    return out


def _softnet_drops() -> list[int]:
    """Frames the kernel dropped per CPU because its receive backlog was full
    (/proc/net/softnet_stat, 2nd column; netdev_max_backlog): a vcan frame that every
    receiver misses, the controller included."""
    path = Path("/proc/net/softnet_stat")
    if not path.exists():
        return []
    return [int(line.split()[1], 16) for line in path.read_text().splitlines() if line.strip()]


def _wait_sim(log: Path, sim_s: float, procs: list[subprocess.Popen], timeout_s: float) -> None:
    """Wait until candump logged the SWING_STATE frames of ``sim_s`` of plant time."""
    needle = f"{MESSAGES['SWING_STATE'].frame_id:08X}#".encode()
    deadline = time.monotonic() + timeout_s
    while count_in_file(log, needle) * PERIOD_S < sim_s:
        for p in procs:
            assert p.poll() is None, f"{p.args} exited early (rc={p.returncode})"
        assert time.monotonic() < deadline, f"plant time {sim_s} s not reached"
        time.sleep(0.5)


def _last_frame(log: Path, name: str, exclude: frozenset[str] = frozenset()) -> LogFrame:
    """The newest logged frame of ``name`` that is not one of ``exclude`` (frames the test
    injected itself, as ``_frame_str`` gives them). It reads only the log's tail, since the
    VM is slow. The tail grows 16 KB, then 256 KB, then the whole log, for when the sender
    was silent for a while (a stall of ~1.5 s in the VM left none in the last 16 KB)."""
    fid = MESSAGES[name].frame_id
    size = log.stat().st_size
    for span in (16384, 262144, size):
        with log.open("rb") as fh:
            fh.seek(max(0, size - span))
            lines = fh.read().decode(errors="replace").splitlines()
        tail = lines[1:] if span < size else lines  # the first line may be cut
        tail_log = log.with_suffix(".tail")
        tail_log.write_text("\n".join(tail) + "\n")
        found = [f for f in read_candump(tail_log)
                 if f.can_id == fid and _frame_str(f) not in exclude]
        if found or span >= size:
            break
    assert found, f"no {name} frame in {log}"
    return found[-1]


def _cansend(tool: str, frames: list[str]) -> None:
    """One shell runs cansend for each frame, back to back (few process starts, tight gaps)."""
    script = "; ".join(f"{tool} {CHANNEL} {fr}" for fr in frames)
    subprocess.run(["sh", "-c", script], check=True, timeout=300)


@pytest.fixture(scope="module")
def realtime_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RealtimeRun]:
    tools = can_utils()
    tmp = tmp_path_factory.mktemp("realtime")
    log = tmp / "realtime.log"
    config = tmp / "service.toml"
    config.write_text(f"[fault_policy]\nstale_cycles = {STALE_CYCLES}\n" + REALTIME_SECTION)
    walls: dict[str, float] = {}
    procs: list[subprocess.Popen] = []
    drops0 = _softnet_drops()
    t_start = time.monotonic()
    try:
        dump = start(candump_cmd(tools), log)
        procs.append(dump)
        ctrl = hil("controller", "--interface", "socketcan", "--channel", CHANNEL,
                   "--config", str(config), *SLOW_SWITCH, "--record", str(tmp / "ticks.csv"),
                   "--no-telemetry", log=tmp / "controller.log")
        procs.append(ctrl)
        wait_for_text(tmp / "controller.log", "mode=realtime", ctrl, START_TIMEOUT_S)
        walls["controller_start_s"] = time.monotonic() - t_start
        emu = hil("emulator", "--interface", "socketcan", "--channel", CHANNEL, "--realtime",
                  "--scenario", "paper-flat", "--sensors", "ideal",
                  "--out", str(tmp / "truth.csv"), log=tmp / "emulator.log", nice=EMULATOR_NICE,
                  cpus=OTHERS_CPUS)
        procs.append(emu)
        wait_for_text(tmp / "controller.log", "INIT -> ACTIVE", ctrl, START_TIMEOUT_S)
        walls["active_after_s"] = time.monotonic() - t_start
        _wait_sim(log, INJECT_AT_SIM_S, [ctrl, emu], REALTIME_RUN_TIMEOUT_S)
        kernel_filters = _read_kernel_filters()

        t_inj0 = time.time()
        _cansend(tools["cansend"], [fr for fr in FOREIGN_FRAMES for _ in range(FOREIGN_REPEAT)])
        bad: list[str] = []
        for _ in range(BAD_CRC_FRAMES):  # a recent genuine frame with one payload bit flipped
            # not the last injected one: when no genuine frame has reached candump's log since
            # (the emulator stalls in the VM), that is the newest, and flipping its bit back
            # gives the genuine frame again: a counter repeat, not a CRC error (seen in CI)
            f = _last_frame(log, "MOTOR_PRESSURES", exclude=frozenset(bad))
            data = bytearray(f.data)
            data[0] ^= 0x01
            bad.append(f"{f.can_id:08X}#{bytes(data).hex().upper()}")
            _cansend(tools["cansend"], [bad[-1]])
            time.sleep(0.3)
        old = _last_frame(log, "LINK_ANGLES")  # valid CRC, an old counter
        dup = _frame_str(old)
        _cansend(tools["cansend"], [dup])
        # the same copy as a back-to-back burst (one cangen process): the codec re-syncs a
        # counter after a gap > 3 cycles (15 ms), longer than cansend's start-up in the VM
        subprocess.run([tools["cangen"], CHANNEL, "-e", "-I", f"{old.can_id:08X}",
                        "-L", str(len(old.data)), "-D", old.data.hex().upper(), "-g", "0",
                        "-n", str(DUPLICATE_BURST)], check=True, timeout=120)
        t_inj1 = time.time()
        walls["inject_s"] = t_inj1 - t_inj0

        _wait_sim(log, KILL_AT_SIM_S, [ctrl, emu], REALTIME_RUN_TIMEOUT_S)
        kill_time = time.time()
        emu.send_signal(signal.SIGKILL)
        emu.wait(timeout=60)
        time.sleep(AFTER_KILL_WAIT_S)
        controller_rc = stop(ctrl)
        time.sleep(0.5)
        stop(dump)
        walls["run_s"] = time.monotonic() - t_start
    finally:
        kill_all(procs)
    t_dec = time.monotonic()
    frames = cantools_decode(log)
    walls["cantools_decode_s"] = time.monotonic() - t_dec
    print(f"real-time run walls: {walls}")
    print(f"kernel receive-backlog drops per CPU during the run: "
          f"{[b - a for a, b in zip(drops0, _softnet_drops(), strict=False)]}")
    yield RealtimeRun(
        tmp=tmp, frames=frames, ticks=read_csv(tmp / "ticks.csv"),
        controller_log=(tmp / "controller.log").read_text(), controller_rc=controller_rc,
        injected_bad_crc=bad, injected_dup=dup, inject_window=(t_inj0, t_inj1),
        kill_time=kill_time, kernel_filters=kernel_filters, walls=walls,
    )


def _send_failures(run: RealtimeRun) -> list[str]:
    """The processes' logged send failures (a counter gap on the wire is either one of these
    or a frame candump missed)."""
    return [ln for log in ("emulator.log", "controller.log")
            for ln in (run.tmp / log).read_text().splitlines() if "failed" in ln][:5]


def _cycle_report(run: RealtimeRun, frames: list[LogFrame]) -> dict[str, float]:
    """Median periods [s] of every message on candump's wall clock (the controller's frames
    while it ran ACTIVE and fed; CTRL_STATUS between frames with unchanged state and faults),
    printed with the controller's tick timing, before any assertion looks at them."""
    valve = _by_name(frames, "VALVE_CMD")
    active = [f for f in valve if f.signals["enable"] == 1 and f.ts < run.kill_time]
    medians = {}
    periods = np.diff([f.ts for f in active])
    medians["VALVE_CMD"] = float(np.median(periods))
    status = _by_name(frames, "CTRL_STATUS")
    same = [
        b.ts - a.ts for a, b in itertools.pairwise(status)
        if {k: v for k, v in a.signals.items() if k == "state" or k.startswith("flt_")}
        == {k: v for k, v in b.signals.items() if k == "state" or k.startswith("flt_")}
    ]
    medians["CTRL_STATUS"] = float(np.median(same))
    for name in (*SENSOR_SET, "OPERATOR_CMD"):
        medians[name] = float(np.median(np.diff([f.ts for f in _by_name(frames, name)])))
    print("median periods [ms]: " + ", ".join(f"{k} {v * 1e3:.2f}" for k, v in medians.items()))
    tk = run.ticks
    pct = (50, 90, 99)
    print("controller ticks: compute p50/p90/p99 [ms] "
          + "/".join(f"{np.percentile(tk['compute_s'], q) * 1e3:.2f}" for q in pct)
          + ", lateness p50/p90/p99 [ms] "
          + "/".join(f"{np.percentile(tk['lateness_s'], q) * 1e3:.2f}" for q in pct)
          + ", tick-start period p10/p50/p90 [ms] "
          + "/".join(f"{np.percentile(np.diff(tk['t_mono']), q) * 1e3:.2f}" for q in (10, 50, 90))
          + f"; VALVE_CMD wire period p10/p90 [ms] {np.percentile(periods, 10) * 1e3:.2f}/"
          f"{np.percentile(periods, 90) * 1e3:.2f}")
    print([ln for ln in run.controller_log.splitlines() if "stopped state=" in ln])
    return medians


def _genuine(run: RealtimeRun) -> list[LogFrame]:
    """The frames the two processes sent: injected and foreign frames removed.

    The injected copies have the same bytes as a genuine frame, and so can later genuine
    frames: once the links stand still, LINK_ANGLES repeats itself every 16 frames (the
    alive counter wraps; seen in the VM, 4.4 s apart). So a frame with the copied bytes is
    kept only where it continues its message's counter sequence (the genuine original, and
    a genuine repeat); the copies follow the original (the same counter) or come out of
    sequence later, and are dropped. A copy can also land where its counter happens to
    continue the sequence (the copied frame was a multiple of 16 frames old: candump's log
    lags under qemu); then the genuine frame after it repeats that counter, so a copy is
    also dropped when the next frame of its message with other bytes carries its counter.
    """
    ids = {m.frame_id for m in MESSAGES.values()}
    mine = [f for f in run.frames
            if f.extended and f.can_id in ids and _frame_str(f) not in run.injected_bad_crc]
    out: list[LogFrame] = []
    last_counter: dict[int, int] = {}
    for i, f in enumerate(mine):
        counter = int(f.signals["Counter"]) if "Counter" in f.signals else None
        if _frame_str(f) == run.injected_dup and counter is not None:
            prev = last_counter.get(f.can_id)
            if prev is not None and (counter - prev) % 16 != 1:
                continue  # an injected copy
            nxt = next((g for g in mine[i + 1:] if g.can_id == f.can_id
                        and _frame_str(g) != run.injected_dup), None)
            if nxt is not None and int(nxt.signals["Counter"]) == counter:
                continue  # a copy in sequence by chance: the genuine frame follows it
        if counter is not None:
            last_counter[f.can_id] = counter
        out.append(f)
    return out


def _safe_report(run: RealtimeRun) -> str:
    """Why the controller left ACTIVE before the kill, if it did: its logged state changes
    and the largest gap of each sensor message on candump's clock before the kill (a gap
    longer than the stale limit on the wire is the emulator starved, not the controller)."""
    changes = [ln for ln in run.controller_log.splitlines() if " state " in ln and " -> " in ln]
    gaps = []
    for name in SENSOR_SET:
        ts = np.array([f.ts for f in _by_name(run.frames, name) if f.ts < run.kill_time])
        if ts.size > 1:
            d = np.diff(ts)
            gaps.append(f"{name} max gap {d.max():.3f} s at +{ts[int(d.argmax())] - ts[0]:.1f} s")
    return (f"state changes: {changes[:8]}; wire gaps before the kill (stale limit "
            f"{STALE_CYCLES * PERIOD_S:.3f} s): {gaps}")


def test_realtime_controller_stops_cleanly_and_tracks(realtime_run: RealtimeRun) -> None:
    run = realtime_run
    assert run.controller_rc == 0, run.controller_log[-3000:]
    assert "signal SIGTERM" in run.controller_log and "stopped state=" in run.controller_log
    assert "Traceback" not in run.controller_log
    if PIN:  # the [realtime] settings took effect (root in the VM)
        assert "pinned to CPU 1" in run.controller_log, run.controller_log[:3000]
        assert "SCHED_FIFO priority 50" in run.controller_log, run.controller_log[:3000]
    valve = _by_name(run.frames, "VALVE_CMD")
    assert _is_neutral(valve[-1]), valve[-1].line
    # the test-bench switch (VM only) is loud: a WARNING at the start and its CTRL_STATUS bit
    assert ("TEST BENCH ONLY: --test-slow-fault-reaction" in run.controller_log) == IN_VM
    status = _by_name(run.frames, "CTRL_STATUS")
    assert status and all(f.signals["test_slow_fault_reaction"] == int(IN_VM) for f in status)

    tk = run.ticks
    state = tk["state"]
    first_active = int(np.argmax(state == 1))
    assert state[first_active] == 1
    # ticks from the first ACTIVE to the kill (tick t_mono is the controller's monotonic clock:
    # the kill is located by the first tick whose inputs went stale, i.e. the last ACTIVE run)
    last_active = int(len(state) - 1 - np.argmax(state[::-1] == 1))
    window = slice(first_active, last_active + 1)
    active_fraction = float(np.mean(state[window] == 1))
    e = tk["e_w_meas"][window][state[window] == 1]
    omega_d = tk["omega_d"][window][state[window] == 1]
    ok = np.isfinite(e) & np.isfinite(omega_d)
    e, omega_d = e[ok], omega_d[ok]
    rms = float(np.sqrt(np.mean(e**2)))
    rms_d = float(np.sqrt(np.mean(omega_d**2)))
    print(f"real time on vcan0: {len(state)} ticks, active fraction {active_fraction:.3f}, "
          f"RMS e_w_meas {rms:.3e} rad/s ({rms / rms_d:.2f} of omega_d's {rms_d:.3f}), "
          f"max |e| {np.max(np.abs(e)):.3e}")
    report = _safe_report(run)
    print(report)
    assert active_fraction > 0.9, report
    assert e.size > 100
    assert rms <= (VM_RMS_FRACTION * rms_d if IN_VM else REALTIME_RMS_BOUND)
    # the loop really moved the swing and stopped it: omega follows omega_d up and back
    w = tk["omega_meas"][window]
    assert np.nanmax(w) >= 0.8 * 0.5  # paper-flat: omega_input 0.5 rad/s for 5 s
    w = w[np.isfinite(w)]
    if IN_VM:  # the last 30 distinct samples (~0.45 s of plant time; the VM's ticks repeat
        # each sample ~3 times, and after the kill the last one for the whole stale limit)
        samples = w[np.r_[True, np.diff(w) != 0.0]][-30:]
        assert float(np.mean(np.abs(samples))) < STOPPED_BOUND, samples
    else:
        assert abs(w[-1]) < 0.05


def test_candump_log_decodes_with_cycle_times_counters_and_crcs(
    realtime_run: RealtimeRun,
) -> None:
    run = realtime_run
    assert crc8_sae_j1850(b"123456789") == 0x4B  # the CRC-8/SAE-J1850 check value
    frames = _genuine(run)
    medians = _cycle_report(run, frames)
    names = {f.name for f in frames}
    assert names == set(MESSAGES), names  # every message of the DBC was on the bus

    for name, msg in MESSAGES.items():
        mine = _by_name(frames, name)
        # CRC: independent bitwise CRC-8/J1850 over E2EDataID (from the DBC) + payload
        bad = [f.line for f in mine if not crc_ok(msg, f.data)]
        assert not bad, (name, bad[:5])
        assert all(int(f.signals["CRC"]) == f.data[-1] for f in mine)
        # counter +1 modulo 16 per transmission (cantools-decoded Counter signal)
        counters = [int(f.signals["Counter"]) for f in mine]
        steps = {(b - a) % 16 for a, b in itertools.pairwise(counters)}
        gaps = [(a.line, b.line) for a, b in itertools.pairwise(mine)
                if (int(b.signals["Counter"]) - int(a.signals["Counter"])) % 16 != 1]
        assert steps == {1}, (name, steps, gaps[:3], run.injected_dup, _send_failures(run))
    # the checker can fail: the injected frames break CRC / counter sequence
    for s in run.injected_bad_crc:
        f = next(f for f in run.frames if _frame_str(f) == s)
        assert not crc_ok(MESSAGES["MOTOR_PRESSURES"], f.data)

    valve = _by_name(frames, "VALVE_CMD")
    for f in valve:
        assert 0.0 <= f.signals["i_a"] <= 1000.0 and 0.0 <= f.signals["i_b"] <= 1000.0, f.line
    assert max(max(f.signals["i_a"], f.signals["i_b"]) for f in valve) > 0.0

    checked = OUTPUTS if IN_VM else tuple(MESSAGES)
    for name in checked:
        nominal = MESSAGES[name].cycle_ms / 1000.0
        assert abs(medians[name] - nominal) <= CYCLE_TOLERANCE * nominal, (name, medians[name])
    # the emulator's schedule in its own time base: one sensor set per 5 ms step, in order,
    # OPERATOR_CMD every GenMsgCycleTime ratio-th step (exact on the wire, whatever the clock)
    emu_ids = {MESSAGES[n].frame_id: n for n in (*SENSOR_SET, "OPERATOR_CMD")}
    seq = [emu_ids[f.can_id] for f in frames if f.can_id in emu_ids]
    ratio = MESSAGES["OPERATOR_CMD"].cycle_ms // MESSAGES["SWING_STATE"].cycle_ms
    steps, k = 0, 0
    while k < len(seq):
        if steps % ratio == 0:
            assert seq[k] == "OPERATOR_CMD", (k, seq[k:k + 5])
            k += 1
        chunk = tuple(seq[k:k + 3])
        if len(chunk) < 3:  # killed mid-set
            assert chunk == SENSOR_SET[:len(chunk)], chunk
            break
        assert chunk == SENSOR_SET, (k, chunk)
        k += 3
        steps += 1
    assert steps * PERIOD_S >= KILL_AT_SIM_S - 0.5


def test_injected_bad_crc_and_stale_counter_are_rejected_and_control_goes_on(
    realtime_run: RealtimeRun,
) -> None:
    run = realtime_run
    t0, t1 = run.inject_window
    # every injected frame really was on the bus
    logged = [_frame_str(f) for f in run.frames]
    for s in run.injected_bad_crc:
        assert s in logged
    assert logged.count(run.injected_dup) >= 1 + 1  # the genuine frame and the copies

    _, rejected = final_counters(run.controller_log)
    assert rejected["crc"] == len(run.injected_bad_crc), rejected
    n_counter = rejected["counter_repeat"] + rejected["counter_jump"]
    assert n_counter >= DUPLICATE_BURST - 1, rejected  # every copy after the burst's first
    status = _by_name(run.frames, "CTRL_STATUS")
    before = [f for f in status if f.ts < t0]
    after = [f for f in status if t1 < f.ts < run.kill_time]
    assert before and after
    assert before[-1].signals["rej_crc"] == 0 and before[-1].signals["rej_counter"] == 0
    assert after[-1].signals["rej_crc"] == len(run.injected_bad_crc)
    assert after[-1].signals["rej_counter"] == n_counter
    print(f"rejected (controller log): {rejected}; CTRL_STATUS after injection: "
          f"rej_crc {after[-1].signals['rej_crc']:.0f}, "
          f"rej_counter {after[-1].signals['rej_counter']:.0f}")
    # ...and it kept controlling: ACTIVE throughout, enabled VALVE_CMDs keep coming
    assert all(f.signals["state"] == 1 for f in status if t0 - 0.5 < f.ts < run.kill_time), (
        _safe_report(run))
    valve_after = [f for f in _by_name(run.frames, "VALVE_CMD") if t1 < f.ts < run.kill_time]
    assert len(valve_after) > 50
    assert all(f.signals["enable"] == 1 for f in valve_after)


def test_emulator_killed_controller_goes_safe_within_stale_limit(
    realtime_run: RealtimeRun,
) -> None:
    run = realtime_run
    sensor_ids = {MESSAGES[n].frame_id for n in SENSOR_SET}
    frames = _genuine(run)
    last_sensor = max(i for i, f in enumerate(frames) if f.can_id in sensor_ids)
    t_last = frames[last_sensor].ts
    valve = [f for f in frames if f.name == "VALVE_CMD"]
    before = [f for f in valve if f.ts <= t_last]
    after = [f for f in valve if f.ts > t_last]
    assert before and before[-1].signals["enable"] == 1  # it was ACTIVE when the plant died
    first_neutral = next(i for i, f in enumerate(after) if _is_neutral(f))
    delay_ms = (after[first_neutral].ts - t_last) * 1e3
    print(f"emulator SIGKILL: first neutral VALVE_CMD after {first_neutral} enabled ones "
          f"({delay_ms:.1f} ms wall after the last sensor frame; stale limit "
          f"{STALE_CYCLES:g} cycles)")
    # deadlines lie on the 5 ms grid (no phase corrections without sensor sets), so at most
    # stale_cycles + 1 ticks fit before the limit; in the VM some more for the controller's
    # receive lag (its t_rx is when its notifier decoded the frame, after candump's stamp);
    # since the grid free-runs at exactly 5 ms with the VM's slow sender, ~600 ticks fit in the 3 s
    assert first_neutral <= math.floor(STALE_CYCLES) + 1 + (KILL_LAG_TICKS if IN_VM else 0)
    assert all(_is_neutral(f) for f in after[first_neutral:])
    status = [f for f in frames if f.name == "CTRL_STATUS" and f.ts > after[first_neutral].ts]
    assert status and all(f.signals["state"] == 2 for f in status)
    stale_bits = [f"flt_{n.lower()}_stale" for n in SENSOR_SET]
    assert any(status[0].signals[b] == 1 for b in stale_bits), status[0].signals
    assert "ACTIVE -> SAFE" in run.controller_log and "stale" in run.controller_log


def test_kernel_filters_keep_foreign_ids_away_from_the_controller(
    realtime_run: RealtimeRun,
) -> None:
    run = realtime_run
    logged = [_frame_str(f) for f in run.frames]
    for fr in FOREIGN_FRAMES:  # the flood was on the bus (candump has no filter)...
        assert logged.count(fr) == FOREIGN_REPEAT, fr
    accepted, rejected = final_counters(run.controller_log)
    assert rejected["unknown_id"] == 0, rejected  # ...and never reached the controller
    assert accepted["VALVE_CMD"] == 0 and accepted["CTRL_STATUS"] == 0, accepted
    assert all(accepted[n] > 0 for n in INPUTS), accepted
    # kernel view: the CAN core's filter receivers on vcan0 are exactly the controller's four
    # input ids and the emulator's VALVE_CMD, full 29-bit masks (candump listens unfiltered)
    eff = 0x80000000
    got = sorted((can_id, mask) for _, can_id, mask, _ in run.kernel_filters)
    want = sorted((MESSAGES[n].frame_id | eff, 0x1FFFFFFF | eff) for n in (*INPUTS, "VALVE_CMD"))
    assert got == want, [(hex(a), hex(b)) for a, b in got]
    print("kernel filters on vcan0: " + ", ".join(
        f"{cid:08X}/{mask:08X} matches={n}" for _, cid, mask, n in run.kernel_filters))

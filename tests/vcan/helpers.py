"""Helpers of the real-vcan0 loop tests (tests/vcan/test_vcan_loop.py).

Everything that checks the bus here is deliberately independent of the project's code: the
DBC facts (frame ids, cycle times, E2EDataID) come from cantools' DBC parser, the CRC is a
bitwise CRC-8/SAE-J1850 written here, frames are read from can-utils' ``candump -L`` log and
decoded by cantools (its candump log reader and its message decoder, the code path of ``python
-m cantools decode``, called in this process: a second interpreter costs ~20 s to start in the
VM), never by ``hil.can.codec``.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cantools
import pytest

PY = sys.executable
REPO = Path(__file__).resolve().parents[2]
DBC_PATH = REPO / "dbc" / "excavator_swing.dbc"
IN_VM = os.environ.get("VCAN_VM_GUEST") == "1"

# candump -L line: "(1700000000.123456) vcan0 0CFF2011#0011..." (ID: 3 or 8 hex digits)
CANDUMP_LINE = re.compile(
    r"\((?P<ts>\d+\.\d{6})\) (?P<iface>\S+) "
    r"(?P<id>[0-9A-F]{8}|[0-9A-F]{3})#(?P<data>(?:[0-9A-F]{2})*)"
)


# ---------------------------------------------------------------- independent CRC-8/J1850
def crc8_sae_j1850(data: bytes) -> int:
    """CRC-8/SAE-J1850, bitwise: poly 0x1D, init 0xFF, no reflection, final XOR 0xFF."""
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


# ---------------------------------------------------------------- DBC facts via cantools
@dataclass(frozen=True)
class DbcMessage:
    name: str
    frame_id: int  #: 29-bit identifier
    length: int  #: bytes
    cycle_ms: int  #: GenMsgCycleTime
    data_id: int  #: E2EDataID attribute
    senders: tuple[str, ...]


def dbc_messages(path: Path = DBC_PATH) -> dict[str, DbcMessage]:
    """Every message of the DBC with its cycle time and E2EDataID (cantools' DBC attributes)."""
    db = cantools.database.load_file(str(path), database_format="dbc")
    out: dict[str, DbcMessage] = {}
    for m in db.messages:
        attrs = m.dbc.attributes
        out[m.name] = DbcMessage(
            name=m.name, frame_id=m.frame_id, length=m.length,
            cycle_ms=int(attrs["GenMsgCycleTime"].value), data_id=int(attrs["E2EDataID"].value),
            senders=tuple(m.senders),
        )
    return out


def crc_ok(msg: DbcMessage, data: bytes) -> bool:
    """The frame's last byte is the CRC over E2EDataID (low byte first) + the other bytes."""
    prefix = bytes((msg.data_id & 0xFF, msg.data_id >> 8))
    return crc8_sae_j1850(prefix + data[:-1]) == data[-1]


def counter_of(data: bytes) -> int:
    """The 4-bit Counter (this DBC: the low nibble of the byte before the CRC).

    Taken from the cantools-decoded signals in the tests; this raw accessor exists only to
    build injected frames."""
    return data[-2] & 0x0F


# ---------------------------------------------------------------- candump log
@dataclass
class LogFrame:
    """One candump -L line, with the cantools CLI decode attached (if it decoded)."""

    ts: float
    can_id: int
    extended: bool
    data: bytes
    line: str
    name: str | None = None  #: DBC message name from cantools decode (None: not decoded)
    signals: dict[str, float] = field(default_factory=dict)


def read_candump(path: Path) -> list[LogFrame]:
    frames = []
    for line in path.read_text().splitlines():
        m = CANDUMP_LINE.fullmatch(line.strip())
        if m is None:
            continue
        frames.append(LogFrame(ts=float(m["ts"]), can_id=int(m["id"], 16),
                               extended=len(m["id"]) == 8, data=bytes.fromhex(m["data"]),
                               line=line.strip()))
    return frames


def cantools_decode(log: Path, dbc: Path = DBC_PATH) -> list[LogFrame]:
    """Decode a candump -L log with cantools (not the project's codec), as ``python -m cantools
    decode --no-decode-choices`` does: cantools' own candump reader parses the lines (it must
    find the frames :func:`read_candump` found), the DBC is loaded strict, and each frame is
    decoded by its message's ``decode_simple`` (no truncated or excess data); an unknown
    identifier or a wrong size leaves the frame undecoded (``name`` None), as the CLI prints
    "Unknown frame id" / the decode error for it."""
    frames = read_candump(log)
    db = cantools.database.load_file(str(dbc), database_format="dbc", strict=True)
    with log.open() as fh:
        parsed = [fr for _line, fr in cantools.logreader.Parser(fh).iterlines(keep_unknowns=True)
                  if fr is not None]
    assert len(parsed) == len(frames), (len(parsed), len(frames))
    for f, fr in zip(frames, parsed, strict=True):
        assert (fr.frame_id, bytes(fr.data)) == (f.can_id, f.data), f.line
        try:
            message = db.get_message_by_frame_id(fr.frame_id)
            values = message.decode_simple(bytes(fr.data), decode_choices=False,
                                           allow_truncated=False, allow_excess=False)
        except (KeyError, cantools.database.DecodeError):
            continue
        f.name = message.name
        f.signals = {k: float(v) for k, v in values.items()}
    return frames


# ---------------------------------------------------------------- processes
def can_utils() -> dict[str, str]:
    """Paths of candump/cansend/cangen (as the conftest fixture: fail inside the VM, else
    skip)."""
    paths = {name: shutil.which(name) for name in ("candump", "cansend", "cangen")}
    missing = [name for name, p in paths.items() if p is None]
    if missing:
        msg = f"can-utils not installed ({', '.join(missing)} missing): apt-get install can-utils"
        if IN_VM:
            pytest.fail(msg)
        pytest.skip(msg)
    return {name: str(p) for name, p in paths.items()}


def start(argv: Sequence[str], log: Path, nice: int = 0,
          cpus: set[int] | None = None) -> subprocess.Popen:
    """Start a process with stdout+stderr into ``log`` (unbuffered Python output), at
    niceness ``nice`` and, when given, restricted to the CPUs ``cpus``."""
    env = dict(os.environ, PYTHONUNBUFFERED="1", MPLBACKEND="Agg")
    prefix = ["nice", "-n", str(nice)] if nice else []
    pin = None if cpus is None else (lambda: os.sched_setaffinity(0, cpus))
    return subprocess.Popen([*prefix, *argv], stdout=log.open("w"), stderr=subprocess.STDOUT,
                            env=env, cwd=REPO, preexec_fn=pin)


def hil(*args: str, log: Path, nice: int = 0, cpus: set[int] | None = None) -> subprocess.Popen:
    return start([PY, "-m", "hil.cli", *args], log, nice=nice, cpus=cpus)


def wait_for_text(path: Path, text: str, proc: subprocess.Popen, timeout_s: float) -> None:
    """Wait until ``text`` appears in the file ``path`` (a process log); fail early if the
    process died."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if path.exists() and text in path.read_text(errors="replace"):
            return
        if proc.poll() is not None:
            raise AssertionError(f"process exited (rc={proc.returncode}) before {text!r}:\n"
                                 + path.read_text(errors="replace")[-3000:])
        time.sleep(0.5)
    raise AssertionError(f"{text!r} not in {path} after {timeout_s} s:\n"
                         + path.read_text(errors="replace")[-3000:])


def stop(proc: subprocess.Popen, sig: int = signal.SIGTERM, timeout_s: float = 120.0) -> int:
    """Send ``sig`` and wait for the exit code."""
    if proc.poll() is None:
        proc.send_signal(sig)
    return proc.wait(timeout=timeout_s)


def kill_all(procs: Iterable[subprocess.Popen]) -> None:
    """Teardown guard: SIGKILL whatever of ``procs`` still runs (only our own children)."""
    for p in procs:
        if p.poll() is None:
            p.kill()
            p.wait(timeout=30)


def count_in_file(path: Path, needle: bytes) -> int:
    """How often ``needle`` occurs in ``path`` (cheap progress probe of a growing log)."""
    try:
        return path.read_bytes().count(needle)
    except FileNotFoundError:
        return 0


def final_counters(controller_log: str) -> tuple[dict[str, int], dict[str, int]]:
    """``accepted`` and ``rejected`` dicts of the controller's final "stopped ..." line."""
    m = re.search(r"stopped state=\S+ .*accepted=(\{[^}]*\}) rejected=(\{[^}]*\})",
                  controller_log)
    assert m is not None, controller_log[-3000:]
    parse = lambda s: {k: int(v) for k, v in re.findall(r"'(\w+)': (\d+)", s)}  # noqa: E731
    return parse(m[1]), parse(m[2])

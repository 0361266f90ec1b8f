"""The vcan tests' own decoder on any host: :func:`tests.vcan.helpers.cantools_decode` (cantools'
candump reader and message decoder in the test process) gives for every line of a candump -L
log what the cantools command line (``python -m cantools decode --single-line
--no-decode-choices``) prints for it: the same message name and signal values, and no decode
where the CLI prints "Unknown frame id" or a decode error."""

from __future__ import annotations

import random
import re
import subprocess
import sys
from pathlib import Path

import cantools

from tests.vcan.helpers import DBC_PATH, cantools_decode

# the CLI's line: "<candump line> :: NAME(sig: 1.0 unit, ...)" or "<candump line> :: <why not>"
CLI_LINE = re.compile(
    r"^(?P<frame>.*?) :: (?:(?P<name>[A-Za-z_][A-Za-z0-9_]*)\((?P<sigs>.*)\)|.*)$")
CLI_SIGNAL = re.compile(r"(?P<sig>[A-Za-z_][A-Za-z0-9_]*): (?P<val>[-+0-9.eE]+)")
FRAMES_PER_MESSAGE = 4
#: ``python -m cantools`` without asammdf's import (pandas, pyarrow: seconds; hil.common.pythoncan)
CANTOOLS_CLI = ("import sys; from hil.common.pythoncan import install; install(); "
                "import cantools; sys.exit(cantools._main())")


def _log(path: Path) -> Path:
    """Random payloads of every DBC message, plus frames the DBC cannot decode."""
    db = cantools.database.load_file(str(DBC_PATH))
    rnd = random.Random(7)
    t, lines = 1700000000.0, []
    for m in db.messages * FRAMES_PER_MESSAGE:
        t += 0.001
        data = bytes(rnd.randrange(256) for _ in range(m.length))
        lines.append(f"({t:.6f}) vcan0 {m.frame_id:08X}#{data.hex().upper()}")
    valve = db.get_message_by_name("VALVE_CMD").frame_id
    lines += [f"({t + 1:.6f}) vcan0 18FEF100#0102030405060708",  # not in the DBC, 29-bit
              f"({t + 2:.6f}) vcan0 7FF#00",  # not in the DBC, 11-bit
              f"({t + 3:.6f}) vcan0 {valve:08X}#0011"]  # too short for VALVE_CMD
    path.write_text("\n".join(lines) + "\n")
    return path


def test_the_in_process_decode_equals_the_cantools_command_line(tmp_path: Path) -> None:
    log = _log(tmp_path / "candump.log")
    frames = cantools_decode(log)
    with log.open() as stdin:
        out = subprocess.run(
            [sys.executable, "-c", CANTOOLS_CLI, "decode", "--single-line", "--no-decode-choices",
             str(DBC_PATH)], stdin=stdin, capture_output=True, text=True, timeout=120,
            check=True).stdout.splitlines()
    assert len(out) == len(frames) == len(log.read_text().splitlines())
    for f, line in zip(frames, out, strict=True):
        m = CLI_LINE.match(line)
        assert m is not None and m["frame"].strip() == f.line, line
        cli_signals = ({s["sig"]: float(s["val"]) for s in CLI_SIGNAL.finditer(m["sigs"])}
                       if m["name"] else {})
        assert (f.name, f.signals) == (m["name"], cli_signals), line
    assert sum(f.name is None for f in frames) == 3


#: a DAQ frame fed to the XCP test's policy before its lists are set up, then a response
EARLY_DAQ = """
from pyxcp.transport.transport_ext import FrameCategory
from tests.vcan.test_vcan_xcp import _policy
p = _policy()
p.feed(FrameCategory.DAQ, 1, 0, bytes([0x10, 1, 2, 3, 4, 5, 6, 7]))
p.feed(FrameCategory.RESPONSE, 2, 0, bytes([0xFF, 0]))
print("early DAQ frames dropped:", p.early_daq)
"""


def test_the_xcp_policy_drops_daq_frames_before_its_lists_exist() -> None:
    """pyxcp's decoder crashes the process on a DAQ frame before its lists are set up; the
    vcan XCP test's policy drops those (a frame of the bus from before the master's kernel
    filter: tests/vcan/test_vcan_xcp.py). In a child process: a crash fails this test."""
    res = subprocess.run([sys.executable, "-c", EARLY_DAQ], capture_output=True, text=True,
                         timeout=120, cwd=Path(__file__).resolve().parents[2])
    assert res.returncode == 0, (res.returncode, res.stderr[-2000:])
    assert "early DAQ frames dropped: 1" in res.stdout

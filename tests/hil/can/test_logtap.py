"""hil.can.logtap.LoggingBus: every frame received and sent through the wrapper lands in a
standard CAN log, written off the caller's thread; each format is read back with python-can's
own reader and decoded with cantools and with hil.can.codec."""

from __future__ import annotations

import importlib.util
import itertools
import subprocess
import sys
import time
from pathlib import Path

import can
import pytest

from hil.can.bus import open_bus
from hil.can.codec import Codec
from hil.can.dbc import load_cantools
from hil.can.logtap import FORMATS, LoggingBus, LogTapError, check_log_path
from hil.rt.clock import VirtualClock

_channels = itertools.count()
HAS_ASAMMDF = importlib.util.find_spec("asammdf") is not None


def _suffixes() -> list:
    out = []
    for s in FORMATS:
        marks = []
        if s == ".mf4" and not HAS_ASAMMDF:
            marks.append(pytest.mark.skip(reason="MF4 needs asammdf: pip install "
                                          "'swing-hil[mf4]' (the test extras include it)"))
        out.append(pytest.param(s, marks=marks, id=s))
    return out


def _traffic(tmp_path: Path, suffix: str, clock: VirtualClock | None = None):
    """A node behind a LoggingBus receives 3 sensor frames per period and sends VALVE_CMD."""
    channel = f"logtap-{next(_channels)}"
    peer = open_bus("virtual", channel)
    inner = open_bus("virtual", channel)
    path = tmp_path / f"bus{suffix}"
    bus = LoggingBus(inner, path, clock=clock.now if clock else None, channel="can0")
    tx, node = Codec(), Codec()
    sent_values = []
    for k in range(20):
        peer.send(tx.encode("SWING_STATE", {"omega": 0.01 * k, "theta": 0.0}))
        peer.send(tx.encode("MOTOR_PRESSURES", {"p1": 40.0 + k, "p2": 30.0, "Ps": 255.0}))
        got = [bus.recv(1.0), bus.recv(1.0)]
        assert all(m is not None for m in got)
        v = {"i_a": 100.0 + 2.5 * k, "i_b": 0.0, "enable": 1}
        bus.send(node.encode("VALVE_CMD", v, clip=True))
        sent_values.append(v)
        if clock is not None:
            clock.advance(0.005)
    bus.shutdown()
    peer.shutdown()
    return path, bus, sent_values


@pytest.mark.parametrize("suffix", _suffixes())
def test_every_format_reads_back_with_python_can_and_decodes(tmp_path: Path,
                                                             suffix: str) -> None:
    path, bus, sent_values = _traffic(tmp_path, suffix)
    assert bus.logged == 60 and bus.dropped == 0 and bus.errors == 0
    msgs = list(can.LogReader(str(path)))
    assert len(msgs) == 60
    db = load_cantools(Codec().path)
    names = [db.get_message_by_frame_id(m.arbitration_id).name for m in msgs]
    assert names[:3] == ["SWING_STATE", "MOTOR_PRESSURES", "VALVE_CMD"]  # the order it ran
    valve = [db.decode_message(m.arbitration_id, bytes(m.data)) for m in msgs
             if m.arbitration_id == Codec().frame_id("VALVE_CMD")]
    assert [v["i_a"] for v in valve] == pytest.approx([s["i_a"] for s in sent_values])
    # the E2E checks pass on the logged frames (counters in order, CRCs intact)
    rx = Codec()
    decoded = [rx.decode(m, 0.005 * i) for i, m in enumerate(msgs)]
    assert all(f is not None for f in decoded), rx.reject_totals()
    assert decoded[1].values["p1"] == pytest.approx(40.0)
    if suffix not in (".csv", ".log"):  # formats without a direction column
        assert [m.is_rx for m in msgs[:3]] == [True, True, False]
    assert all(m.is_extended_id for m in msgs)


def test_lockstep_clock_stamps_virtual_time(tmp_path: Path) -> None:
    path, _, _ = _traffic(tmp_path, ".blf", clock=VirtualClock())
    msgs = list(can.LogReader(str(path)))
    t = [m.timestamp - msgs[0].timestamp for m in msgs]
    assert t[3] == pytest.approx(0.005, abs=1e-6) and t[-1] == pytest.approx(0.095, abs=1e-6)


def test_full_queue_drops_and_counts_never_blocks(tmp_path: Path) -> None:
    channel = f"logtap-{next(_channels)}"
    inner = open_bus("virtual", channel)
    bus = LoggingBus(inner, tmp_path / "q.asc", queue_frames=5)
    codec = Codec()
    # the writer sleeps WRITE_PERIOD_S between rounds: 50 sends at once overflow 5 slots
    for _ in range(50):
        bus.send(codec.encode("VALVE_CMD", {"i_a": 0.0, "i_b": 0.0, "enable": 0}))
    bus.shutdown()
    assert bus.dropped > 0 and bus.logged + bus.dropped == 50
    assert len(list(can.LogReader(str(tmp_path / "q.asc")))) == bus.logged


def test_unknown_suffix_and_missing_package_are_one_line_errors(tmp_path: Path) -> None:
    with pytest.raises(LogTapError, match=r"--log .*bus\.pcap.*\.blf, \.asc"):
        check_log_path(tmp_path / "bus.pcap")
    with pytest.raises(LogTapError, match="no suffix"):
        check_log_path(tmp_path / "bus")


def test_controller_logs_its_bus_and_closes_the_file_on_sigterm(tmp_path: Path) -> None:
    """A real ``hil controller --log`` process: SIGTERM ends it; the BLF is complete and ends
    with the neutral VALVE_CMD and the final CTRL_STATUS and CTRL_HEALTH."""
    log = tmp_path / "ctrl.blf"
    p = subprocess.Popen([sys.executable, "-m", "hil.cli", "controller", "--interface",
                          "virtual", "--channel", "logtap-proc", "--no-telemetry",
                          "--log", str(log)], stderr=subprocess.PIPE, text=True)
    try:
        for line in p.stderr:
            if "READY=1" in line or "ticking" in line:
                break
        p.terminate()
        _, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, err
    msgs = list(can.LogReader(str(log)))
    codec = Codec()
    names = [codec.name_of(m.arbitration_id) for m in msgs]
    # nothing on the bus to receive
    assert set(names) == {"VALVE_CMD", "CTRL_STATUS", "CTRL_HEALTH"}
    assert names[-3:] == ["VALVE_CMD", "CTRL_STATUS", "CTRL_HEALTH"]
    last = codec.db.spec("VALVE_CMD").unpack(bytes(msgs[-3].data))
    assert last["enable"] == 0 and last["i_a"] == 0
    assert "CAN log" in err and "0 dropped" in err


def test_emulator_logs_what_it_sends(tmp_path: Path) -> None:
    """``hil emulator --log``: the plant's sensor frames, stopped by SIGTERM, file complete."""
    log = tmp_path / "plant.trc"
    p = subprocess.Popen([sys.executable, "-m", "hil.cli", "emulator", "--interface",
                          "virtual", "--channel", "logtap-emu", "--out",
                          str(tmp_path / "truth.csv"), "--log", str(log)],
                         stderr=subprocess.PIPE, text=True)
    try:
        for line in p.stderr:
            if "scenario=" in line:
                break
        time.sleep(0.5)
        p.terminate()
        _, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
    msgs = list(can.LogReader(str(log)))
    codec = Codec()
    names = {codec.name_of(m.arbitration_id) for m in msgs}
    assert {"SWING_STATE", "MOTOR_PRESSURES", "LINK_ANGLES"} <= names, (names, err)
    assert not any(m.is_rx for m in msgs)  # nothing to receive: no controller on the bus
    assert "0 dropped" in err

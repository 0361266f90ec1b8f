"""The ``swinghil`` python-can interface: processes on one machine on one bus."""

from __future__ import annotations

import os
import signal
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import pytest

from hil.can.codec import Codec
from hil.can.udsbus import BACKLOG_FRAMES, MEMBERS_FILE, SwingHilBus, pack, unpack


@pytest.fixture
def bus_dir(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("SWINGHIL_BUS_DIR", str(tmp_path / "bus"))
    return tmp_path / "bus"


def test_registered_as_a_python_can_interface(bus_dir: Path) -> None:
    assert "swinghil" in can.VALID_INTERFACES
    with can.Bus(interface="swinghil", channel="c1") as a, can.Bus(interface="swinghil",
                                                                    channel="c1") as b:
        assert isinstance(a, SwingHilBus)
        msg = Codec().encode("SWING_STATE", {"omega": 0.25, "theta": 0.0})
        a.send(msg)
        got = b.recv(2.0)
        assert got is not None and got.arbitration_id == msg.arbitration_id
        assert bytes(got.data) == bytes(msg.data) and got.is_extended_id
        assert abs(got.timestamp - time.time()) < 1.0  # the send time, for arrival times
        assert a.recv(0.0) is None  # not its own frames unless asked
        assert {"interface": "swinghil", "channel": "c1"} in can.detect_available_configs(
            interfaces=["swinghil"])


def test_channels_are_separate_and_filters_apply(bus_dir: Path) -> None:
    with SwingHilBus("x") as a, SwingHilBus("x", can_filters=[
            {"can_id": 0x123, "can_mask": 0x7FF, "extended": False}]) as b, SwingHilBus("y") as c:
        a.send(can.Message(arbitration_id=0x100, is_extended_id=False, data=b"\x01"))
        a.send(can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x02"))
        got = b.recv(2.0)
        assert got is not None and got.arbitration_id == 0x123  # 0x100 filtered out
        assert c.recv(0.2) is None


def test_a_dead_member_is_forgotten_and_a_full_one_never_blocks(bus_dir: Path) -> None:
    a = SwingHilBus("d")
    dead = bus_dir / "d" / "999999-deadbeef.sock"
    import socket

    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(str(dead))
    s.close()  # the file stays, nobody is bound: a process that died
    slow = SwingHilBus("d")  # never reads
    for _ in range(5000):
        a.send(can.Message(arbitration_id=1, data=b"\x00" * 8))
    assert not dead.exists()
    # the slow member's queue and then its backlog filled: frames dropped, send went on
    assert a.dropped > 0 and a.backlog() == BACKLOG_FRAMES
    a.shutdown()
    slow.shutdown()
    # no socket left; the member counter stays (a member joining later increments it)
    assert [p.name for p in (bus_dir / "d").iterdir()] == [MEMBERS_FILE]


def _numbered(i: int) -> can.Message:
    return can.Message(arbitration_id=0x18EFF121, data=i.to_bytes(4, "little"))


def test_a_burst_larger_than_the_kernels_queue_arrives_whole_and_in_order(
        bus_dir: Path) -> None:
    # the kernel queues 10 datagrams a receiving socket (net.unix.max_dgram_qlen): a BAM of
    # 255 packets, a block upload or a tick's DTOs, sent at once to a member that reads
    # later, used to lose all but those; the sender's backlog now holds the rest and its
    # flush thread sends them as the member reads, whatever the sender does meanwhile
    n = 1000
    with SwingHilBus("burst") as tx, SwingHilBus("burst") as rx:
        for i in range(n):
            tx.send(_numbered(i))  # never waits: the member has not read anything yet
        assert tx.dropped == 0 and tx.backlog() > 0
        got = [rx.recv(10.0) for _ in range(n)]
        assert all(m is not None for m in got)
        assert [int.from_bytes(m.data, "little") for m in got] == list(range(n))
        assert rx.recv(0.1) is None and tx.backlog() == 0 and tx.dropped == 0


def test_a_sender_leaving_right_after_a_burst_lets_a_reading_member_take_it(
        bus_dir: Path) -> None:
    n = 500
    got: list[int] = []
    with SwingHilBus("leave") as rx:
        tx = SwingHilBus("leave")

        def read() -> None:
            while len(got) < n and (m := rx.recv(10.0)) is not None:
                got.append(int.from_bytes(m.data, "little"))

        reader = threading.Thread(target=read)
        for i in range(n):
            tx.send(_numbered(i))
        reader.start()
        tx.shutdown()  # waits while the member takes the backlog
        reader.join(20.0)
        assert got == list(range(n)) and tx.dropped == 0


def test_a_member_is_sent_only_what_its_filters_take(bus_dir: Path) -> None:
    # a plant that takes VALVE_CMD only is not sent a DAQ list's DTOs: they would fill its
    # queue and hold its next VALVE_CMD in the sender's backlog behind them
    valve = 0x0C00_1021
    with SwingHilBus("filt") as tx, SwingHilBus("filt", can_filters=[
            {"can_id": valve, "can_mask": 0x1FFF_FFFF, "extended": True}]) as plant:
        for i in range(1000):
            tx.send(_numbered(i))  # DTOs: not for the plant
        tx.send(can.Message(arbitration_id=valve, data=b"\x01"))
        assert tx.backlog() == 0 and tx.dropped == 0  # none of them queued for the plant
        got = plant.recv(5.0)
        assert got is not None and got.arbitration_id == valve
        plant.set_filters(None)  # taking everything now: published, read at the next send
        tx.send(_numbered(7))
        got = plant.recv(5.0)
        assert got is not None and int.from_bytes(got.data, "little") == 7
    assert [p.name for p in (bus_dir / "filt").iterdir()] == [MEMBERS_FILE]


def test_sends_look_at_no_folder_and_a_member_that_joins_gets_the_next_frame(
        bus_dir: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import hil.can.udsbus as udsbus

    calls = []
    for name in ("stat", "listdir", "lstat"):
        real = getattr(os, name)
        monkeypatch.setattr(udsbus.os, name, lambda *a, _r=real, _n=name, **k: (
            calls.append(_n), _r(*a, **k))[1])
    with SwingHilBus("peers") as tx, SwingHilBus("peers") as first:
        tx.send(_numbered(0))  # the folder listed once: a member joined since tx did
        del calls[:]
        for i in range(1, 200):
            tx.send(_numbered(i))
        assert calls == []  # no system call on the folder in the 200 Hz tick's sends
        with SwingHilBus("peers") as late:  # tx never reads: the member counter tells it
            tx.send(_numbered(200))
            got = late.recv(5.0)
            assert got is not None and int.from_bytes(got.data, "little") == 200
        assert [int.from_bytes(first.recv(5.0).data, "little") for _ in range(201)] == list(
            range(201))


def test_pack_round_trip_keeps_flags() -> None:
    m = can.Message(timestamp=12.5, arbitration_id=0x1ABCDEF0, is_extended_id=True,
                    is_fd=True, bitrate_switch=True, dlc=12, data=bytes(range(12)))
    r = unpack(pack(m), "ch")
    assert r is not None and r.timestamp == 12.5 and r.arbitration_id == m.arbitration_id
    assert r.is_fd and r.bitrate_switch and bytes(r.data) == bytes(range(12))
    assert unpack(b"short", "ch") is None


def test_python_can_logger_joins_from_another_process(bus_dir: Path, tmp_path: Path) -> None:
    log = tmp_path / "bus.log"
    env = dict(os.environ, SWINGHIL_BUS_DIR=str(bus_dir))
    # SIGINT at its default in the child: a shell without job control starts background jobs
    # with SIGINT ignored, which the child would inherit and never stop on Ctrl-C
    logger = subprocess.Popen([sys.executable, "-m", "can.logger", "-i", "swinghil", "-c",
                               "tools", "-f", str(log)], env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True,
                              preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not any((bus_dir / "tools").glob("*.sock")):
            assert logger.poll() is None, logger.communicate()[0]  # it died: say why
            time.sleep(0.1)  # wait until the logger has joined
        with SwingHilBus("tools") as tx:
            codec = Codec()
            for _ in range(5):
                tx.send(codec.encode("SWING_STATE", {"omega": 0.1, "theta": 0.0}))
            time.sleep(1.0)
    finally:
        logger.send_signal(signal.SIGINT)  # can.logger closes its file on Ctrl-C
        try:  # communicate: its output is read, so a full pipe cannot block it
            out = logger.communicate(timeout=30)[0]
        except subprocess.TimeoutExpired:
            logger.kill()
            out = logger.communicate()[0]
            pytest.fail(f"can.logger did not stop within 30 s of SIGINT; it printed:\n{out}")
    frames = list(can.LogReader(str(log)))
    assert len(frames) == 5 and frames[0].arbitration_id == Codec().frame_id("SWING_STATE")


def test_new_bus_folders_and_sockets_are_the_users_only(bus_dir: Path) -> None:
    with SwingHilBus("mine") as bus:
        sock = next((bus_dir / "mine").glob("*.sock"))
        assert stat.S_IMODE(os.stat(bus_dir).st_mode) == 0o700
        assert stat.S_IMODE(os.stat(bus_dir / "mine").st_mode) == 0o700
        assert stat.S_IMODE(os.stat(sock).st_mode) == 0o600
        assert bus.channel_info.endswith(f"({bus_dir / 'mine'})")


@pytest.mark.parametrize("which", ["root", "channel"])
def test_a_folder_others_may_write_into_is_refused(bus_dir: Path, which: str) -> None:
    folder = bus_dir if which == "root" else bus_dir / "chan"
    folder.mkdir(parents=True)
    os.chmod(folder, 0o777)  # as another user of a shared sticky /tmp would leave it
    with pytest.raises(can.CanInitializationError) as err:
        SwingHilBus("chan")
    text = str(err.value)
    assert "\n" not in text and str(folder) in text and "0777" in text
    assert "SWINGHIL_BUS_DIR" in text
    assert not list((bus_dir / "chan").glob("*.sock"))  # nothing joined it


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() != 0,
                    reason="needs root to give a folder to another user")
@pytest.mark.parametrize("which", ["root", "channel"])
def test_a_folder_of_another_user_is_refused(bus_dir: Path, which: str) -> None:
    (bus_dir / "chan").mkdir(parents=True, mode=0o700)
    folder = bus_dir if which == "root" else bus_dir / "chan"
    os.chown(folder, 65534, 65534)  # nobody
    with pytest.raises(can.CanInitializationError, match="belongs to uid 65534") as err:
        SwingHilBus("chan")
    assert str(folder) in str(err.value)


def test_the_cli_says_which_folder_in_one_line(bus_dir: Path,
                                               capsys: pytest.CaptureFixture) -> None:
    from hil.cli import main

    (bus_dir / "shared").mkdir(parents=True)
    os.chmod(bus_dir / "shared", 0o777)
    assert main(["controller", "--interface", "swinghil", "--channel", "shared",
                 "--no-telemetry", "--duration", "1"]) != 0
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and str(bus_dir / "shared") in err, err
    assert "Traceback" not in err and "check --interface" not in err


def test_the_bus_root_prefers_the_users_runtime_dir(tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    from hil.can.udsbus import bus_root

    monkeypatch.delenv("SWINGHIL_BUS_DIR", raising=False)
    monkeypatch.setenv("XDG_RUNTIME_DIR", str(tmp_path))
    assert bus_root() == tmp_path / "swing-hil-bus"
    monkeypatch.delenv("XDG_RUNTIME_DIR")
    assert bus_root().name == f"swing-hil-bus-{os.getuid()}"


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() != 0,
                    reason="needs root to give a link to another user")
def test_a_link_planted_by_another_user_is_refused(tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    target = tmp_path / "theirs"
    target.mkdir(mode=0o700)
    link = tmp_path / "bus"
    link.symlink_to(target)
    os.lchown(link, 65534, 65534)  # nobody's link, pointing at a folder of ours
    monkeypatch.setenv("SWINGHIL_BUS_DIR", str(link))
    with pytest.raises(can.CanInitializationError, match="link owned by uid 65534"):
        SwingHilBus("chan")


def test_a_bus_nobody_shuts_down_is_still_collected(bus_dir: Path) -> None:
    import gc
    import weakref

    bus = SwingHilBus("gc")  # its flush thread holds it weakly
    sock = next((bus_dir / "gc").glob("*.sock"))
    ref = weakref.ref(bus)
    del bus
    # the flush thread holds a strong reference only while it flushes (never while it
    # waits), so the bus goes as soon as that pass ends: collect until then
    deadline = time.monotonic() + 10.0
    gc.collect()
    while ref() is not None and time.monotonic() < deadline:
        time.sleep(0.01)
        gc.collect()
    assert ref() is None  # python-can's __del__ shut it down: the socket file went
    assert not sock.exists()

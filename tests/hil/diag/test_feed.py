"""Feeding the fault memory from a running service: the tick sink hands over only changes,
the freeze frame holds the last inputs before the fault, counted faults (rejects, overruns,
health) become DTCs, the thread runs and stops, and the sidecar adds its sink."""

from __future__ import annotations

import time

import pytest

from hil.can import frames
from hil.diag.dm import PGN_DM1, decode_dm
from hil.diag.dtc import dtc_by_key
from hil.diag.feed import FaultFeed, FeedSettings, fault_bit_keys, snapshot
from hil.diag.memory import FaultMemory
from hil.diag.sidecar import DiagSidecar, diag_sidecar
from hil.service.health import BusState
from hil.service.service import ServiceConfig
from tests.hil.diag.test_dm import FakeNode
from tests.hil.service.test_service import Rig


@pytest.fixture
def rig():
    # (the stand-in's inputs come at the tick, not on a sensor grid: no loop-delay estimate)
    r = Rig(ServiceConfig(hold_time_s=0.1, delay_monitor=False))
    yield r
    r.close()


def fed(rig: Rig, **kw) -> FaultFeed:
    memory = FaultMemory(None, heal_s=kw.pop("heal_s", 2.0))
    memory.new_operation_cycle()
    return FaultFeed(rig.svc, memory, settings=FeedSettings(poll_s=0.01),
                     clock=rig.clock.now, monotonic=rig.clock.now, **kw)


def run(rig: Rig, feed: FaultFeed, n: int, skip: tuple[str, ...] = (), step: bool = True
        ) -> None:
    for _ in range(n):
        rig.send_inputs(skip)
        rec = rig.svc.tick(rig.clock.now())
        rig.svc._finish_tick(rec, 0.0)
        feed.on_tick(rec)
        if step:
            feed.step()
        rig.clock.advance(rig.svc.dt_s)
        rig.k += 1


def active(feed: FaultFeed) -> list[str]:
    return [r.defn.key for r in feed.memory.active()]


def test_fault_bits_map_to_their_dtcs():
    assert fault_bit_keys(frames.fault_bit("SWING_STATE", "stale")
                          | frames.FAULT_INPUT_DELAY) == {"swing_state_stale", "input_delay"}
    # conditions are no DTC
    assert fault_bit_keys(frames.FAULT_OPERATOR_DISABLED | frames.FAULT_RECOVERY_PENDING) == set()


def test_only_changes_are_handed_over(rig):
    feed = fed(rig)
    run(rig, feed, 40, step=False)
    assert feed.handed == 1  # the first tick (ACTIVE at once); then nothing
    run(rig, feed, 6, skip=("SWING_STATE",), step=False)
    assert feed.handed == 2 and feed.dropped == 0  # stale and SAFE in one tick


def test_a_stale_input_is_a_dtc_with_the_last_inputs_as_freeze_frame(rig):
    feed = fed(rig)
    run(rig, feed, 20)
    assert active(feed) == []
    run(rig, feed, 6, skip=("SWING_STATE",))
    assert active(feed) == ["swing_state_stale"]
    r = feed.memory.active()[0]
    snap = r.snapshot
    assert snap["state"] == "SAFE" and "SWING_STATE" in str(snap["reason"])
    assert snap["omega"] == pytest.approx(0.01, abs=1e-4)  # the last good SWING_STATE
    assert snap["p1"] == pytest.approx(40.0, abs=0.05) and snap["p2"] == pytest.approx(30.0,
                                                                                      abs=0.05)
    assert snap["omega_d"] == 0.0  # the stand-in controller's diagnostics
    assert snap["inputs_t_s"] < snap["t_s"]
    run(rig, feed, 10)  # fresh again: still active while healing
    assert active(feed) == ["swing_state_stale"] and not feed.memory.active()[0].present
    run(rig, feed, int(2.0 / rig.svc.dt_s) + 2)
    assert active(feed) == [] and [r.defn.key for r in feed.memory.previously_active()] == [
        "swing_state_stale"]


def test_an_input_never_received_is_no_dtc_within_the_startup_time(rig):
    """The plant may start after the controller: a missing input sets its stale DTC only
    after startup_s, unless it was received once (then at once, as ever)."""
    memory = FaultMemory(None, heal_s=0.0)
    memory.new_operation_cycle()
    feed = FaultFeed(rig.svc, memory, settings=FeedSettings(poll_s=0.01, startup_s=0.5),
                     clock=rig.clock.now, monotonic=rig.clock.now)
    run(rig, feed, 40, skip=("SWING_STATE",))  # 0.2 s: SWING_STATE missing, SAFE/INIT
    assert rig.svc.faults & frames.fault_bit("SWING_STATE", "stale")
    assert active(feed) == []
    run(rig, feed, 80, skip=("SWING_STATE",))  # past 0.5 s: a sensor that never came
    assert active(feed) == ["swing_state_stale"]
    r = feed.memory.active()[0]
    assert "missing" in str(r.snapshot["reason"])


def test_an_input_received_once_is_monitored_from_the_start(rig):
    memory = FaultMemory(None, heal_s=0.0)
    memory.new_operation_cycle()
    feed = FaultFeed(rig.svc, memory, settings=FeedSettings(poll_s=0.01, startup_s=60.0),
                     clock=rig.clock.now, monotonic=rig.clock.now)
    run(rig, feed, 10)
    run(rig, feed, 6, skip=("LINK_ANGLES",))
    assert active(feed) == ["link_angles_stale"]


def test_a_crc_reject_is_a_dtc_while_frames_are_rejected(rig):
    feed = fed(rig, heal_s=0.0)
    run(rig, feed, 10)
    bad = rig.codec_tx.encode("LINK_ANGLES", {"q1": 0.5, "q2": 2.0, "q3": 1.5})
    bad.data[0] ^= 0xFF  # the CRC no longer matches
    rig.bus_tx.send(bad)
    run(rig, feed, 1)
    assert "crc_reject" in active(feed)
    run(rig, feed, 2)
    assert "crc_reject" not in active(feed)
    assert feed.memory.record("crc_reject").occurrences == 1


def test_overruns_and_health_flags_are_dtcs(rig):
    feed = fed(rig, heal_s=0.0)
    run(rig, feed, 10)
    rig.svc.stats.overruns += 1
    rig.svc.health.tx_stalled = True
    rig.svc.health.rej_source += 3
    run(rig, feed, 1)
    assert {"overrun", "tx_stalled", "source_reject"} <= set(active(feed))
    rig.svc.health.tx_stalled = False
    run(rig, feed, 2)
    assert active(feed) == []
    for state, key in ((BusState.ERROR_PASSIVE, "error_passive"), (BusState.BUS_OFF, "bus_off")):
        rig.svc.health.bus_state = state
        run(rig, feed, 1)
        assert key in active(feed), state
    rig.svc.health.bus_state = BusState.ERROR_ACTIVE
    rig.svc.health.addr_lost = rig.svc.health.tx_queue_full = True
    run(rig, feed, 1)
    assert {"addr_lost", "tx_queue_full"} <= set(active(feed))


def test_snapshot_leaves_out_non_finite_values(rig):
    feed = fed(rig)
    run(rig, feed, 3)
    rec = rig.svc.tick(rig.clock.now())
    frame = snapshot(rec, None, "why", float("nan"))
    assert "wall_s" not in frame and frame["reason"] == "why"


def test_the_thread_feeds_the_memory_and_runs_dm1(rig):
    node = FakeNode()
    side = diag_sidecar(FaultMemory(None, heal_s=2.0), node_of=lambda _svc: node)(rig.svc)
    assert isinstance(side, DiagSidecar) and side.dm is None  # the node is asked at start
    side.feed.settings = FeedSettings(poll_s=0.01)
    side.start()
    assert side.dm is not None and side.feed.dm is side.dm
    try:
        for _ in range(20):
            rig.tick()  # the service's own sinks: the sidecar added its on_tick
        for _ in range(6):
            rig.tick(skip=("MOTOR_PRESSURES",))
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and not side.memory.active():
            time.sleep(0.02)
        assert [r.defn.key for r in side.memory.active()] == ["motor_pressures_stale"]
        while time.monotonic() < deadline and not any(
                decode_dm(d).dtcs for d in node.of(PGN_DM1)):
            time.sleep(0.02)
        dm1 = [decode_dm(d) for d in node.of(PGN_DM1)]
        d = dtc_by_key()["motor_pressures_stale"]
        assert dm1[-1].dtcs[0].spn == d.spn and dm1[-1].dtcs[0].fmi == d.fmi
        assert dm1[-1].lamps == {"red"}
    finally:
        side.close()
    assert side.feed._thread is None and side.feed.errors == 0


def test_the_memory_file_is_written_at_close(rig, tmp_path):
    path = tmp_path / "faults.json"
    side = diag_sidecar(path)(rig.svc)
    assert side.dm is None  # no J1939 node: the memory only
    side.start()
    for _ in range(10):
        rig.tick()
    for _ in range(6):
        rig.tick(skip=("LINK_ANGLES",))
    side.close()
    again = FaultMemory(path)
    assert [r.defn.key for r in again.records()] == ["link_angles_stale"]


def test_dm2_after_a_restart_lists_the_history_with_its_counts(tmp_path):
    """Two runs of a service on one memory file: the second's DM2 (on request) has the
    first's DTC with its occurrence count; its DM1 is empty. (The feed's passes are run
    here after each tick, on the rig's virtual clock, instead of by its thread.)"""
    path = tmp_path / "faults.json"
    for run_ in range(2):
        rig = Rig(ServiceConfig(hold_time_s=0.1, delay_monitor=False))
        node = FakeNode()
        side = DiagSidecar(rig.svc, FaultMemory(path), node)
        side.feed.clock = side.feed.monotonic = rig.clock.now
        side.memory.heal_s = 0.05
        side.memory.new_operation_cycle()  # what start() does before its thread
        try:
            plan = [()] * 10
            if run_ == 0:  # two occurrences, healed in between
                plan += ([("SWING_STATE",)] * 6 + [()] * 30) * 2
            for skip in plan:
                rig.tick(skip=skip)
                side.feed.step()
        finally:
            side.close()
            rig.close()
    from hil.diag.dm import PGN_DM2

    dm2 = decode_dm(node.providers[PGN_DM2](0xF9))
    d = dtc_by_key()["swing_state_stale"]
    assert [(x.spn, x.fmi, x.oc) for x in dm2.dtcs] == [(d.spn, d.fmi, 2)]
    assert decode_dm(node.providers[PGN_DM1](0xF9)).dtcs == ()


def test_feed_settings_are_checked(tmp_path):
    from hil.diag.dtc import DtcTableError
    from hil.diag.feed import load_feed_settings

    assert load_feed_settings() == FeedSettings(poll_s=0.1, queue_ticks=256, startup_s=10.0)
    bad = tmp_path / "t.toml"
    bad.write_text("[feed]\npoll_s = 0.0\n")
    with pytest.raises(DtcTableError, match=r"feed\.poll_s must be a finite number >= 0.01"):
        load_feed_settings(bad)
    bad.write_text("[feed]\npoll = 0.1\n")
    with pytest.raises(DtcTableError, match=r"feed\.poll: unknown key"):
        load_feed_settings(bad)

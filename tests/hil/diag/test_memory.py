"""The one fault memory: occurrences, healing, DM3/DM11/UDS clears, ISO 14229 status bits,
freeze frames, persistence across restarts (atomic, bounded), bad files."""

from __future__ import annotations

import json
import threading

import pytest

from hil.diag.dtc import dtc_by_key
from hil.diag.memory import OC_MAX, FaultMemory, Status

HEAL = 2.0
S = "swing_state_stale"
C = "crc_reject"
FRAME = {"t_s": 1.0, "state": "SAFE", "omega": 0.25, "omega_d": 0.3, "p1": 100.0,
         "p2": 40.0, "reason": "SWING_STATE stale"}


def mem(path=None, **kw) -> FaultMemory:
    kw.setdefault("heal_s", HEAL)
    m = FaultMemory(path, **kw)
    m.new_operation_cycle()
    return m


def keys(records) -> list[str]:
    return [r.defn.key for r in records]


def test_a_new_fault_is_active_with_its_freeze_frame():
    m = mem()
    assert m.update(frozenset({S}), 1.0, FRAME)
    (r,) = m.active()
    assert r.defn == dtc_by_key()[S] and r.occurrences == 1 and r.present
    assert r.snapshot == FRAME and r.first_snapshot == FRAME and r.first_t_s == 1.0
    assert m.previously_active() == []
    assert not m.update(frozenset({S}), 1.1, {"omega": 9.0})  # nothing new
    assert m.active()[0].snapshot == FRAME and m.active()[0].last_t_s == 1.1


def test_a_fault_heals_after_heal_s_then_is_previously_active():
    m = mem()
    m.update(frozenset({S}), 1.0, FRAME)
    assert m.update(frozenset(), 1.5, {})  # no longer present: still active (healing)
    (r,) = m.active()
    assert not r.present and r.active
    assert not r.uds_status & Status.TEST_FAILED
    assert m.update(frozenset(), 1.5 + HEAL, {})
    assert m.active() == [] and keys(m.previously_active()) == [S]


def test_occurrences_count_inactive_to_active_and_saturate():
    m = mem(heal_s=0.0)
    for k in range(3):
        m.update(frozenset({S}), 2.0 * k, {"k": k})
        m.update(frozenset(), 2.0 * k + 1, {})
    (r,) = m.previously_active()
    assert r.occurrences == 3 and r.first_snapshot == {"k": 0} and r.snapshot == {"k": 2}
    for k in range(3, 200):
        m.update(frozenset({S}), 2.0 * k, {})
        m.update(frozenset(), 2.0 * k + 1, {})
    assert m.previously_active()[0].occurrences == OC_MAX


def test_a_fault_back_while_healing_is_no_new_occurrence():
    m = mem()
    m.update(frozenset({C}), 1.0, FRAME)
    m.update(frozenset(), 1.1, {})
    m.update(frozenset({C}), 1.2, {"other": 1.0})
    (r,) = m.active()
    assert r.occurrences == 1 and r.snapshot == FRAME and r.present


def test_uds_status_bits():
    m = FaultMemory(None, heal_s=HEAL)  # before the first test of the cycle
    untested = (Status.TEST_NOT_COMPLETED_SINCE_LAST_CLEAR
                | Status.TEST_NOT_COMPLETED_THIS_OPERATION_CYCLE)
    assert m.status(S) == untested
    m.update(frozenset({S}), 1.0, FRAME)
    failing = (Status.TEST_FAILED | Status.TEST_FAILED_THIS_OPERATION_CYCLE
               | Status.PENDING_DTC | Status.CONFIRMED_DTC
               | Status.TEST_FAILED_SINCE_LAST_CLEAR | Status.WARNING_INDICATOR_REQUESTED)
    assert m.status(S) == failing == m.active()[0].uds_status
    assert m.status(C) == 0  # tested, never failed
    m.update(frozenset(), 1.5, {})  # gone, healing: the warning indicator stays on
    assert m.status(S) == failing & ~Status.TEST_FAILED
    m.update(frozenset(), 1.5 + HEAL, {})
    assert m.status(S) == failing & ~Status.TEST_FAILED & ~Status.WARNING_INDICATOR_REQUESTED
    m.new_operation_cycle()  # failed last cycle: still pending, confirmed
    assert m.status(S) == (Status.PENDING_DTC | Status.CONFIRMED_DTC
                           | Status.TEST_FAILED_SINCE_LAST_CLEAR
                           | Status.TEST_NOT_COMPLETED_THIS_OPERATION_CYCLE)
    m.update(frozenset(), 0.0, {})
    m.new_operation_cycle()
    m.update(frozenset(), 0.0, {})  # two cycles without a failure: no longer pending
    assert m.status(S) == Status.CONFIRMED_DTC | Status.TEST_FAILED_SINCE_LAST_CLEAR
    m.clear_all()
    assert m.status(S) == Status.TEST_NOT_COMPLETED_SINCE_LAST_CLEAR
    with pytest.raises(KeyError):
        m.status("no_such_dtc")


def test_dm3_clears_previously_active_only():
    m = mem(heal_s=0.0)
    m.update(frozenset({S}), 1.0, FRAME)
    m.update(frozenset(), 2.0, {})
    m.update(frozenset({C}), 3.0, FRAME)
    m.clear_previously_active()
    assert keys(m.active()) == [C] and m.previously_active() == []


def test_dm11_clears_active_ones_no_longer_present():
    m = mem()
    m.update(frozenset({S, C}), 1.0, FRAME)
    m.update(frozenset({S}), 1.5, FRAME)  # C gone, healing: active but not present
    m.update(frozenset({"link_angles_stale"}), 1.6, FRAME)  # S now healing too
    m.update(frozenset({"link_angles_stale"}), 1.8, FRAME)
    m.clear_active()
    assert keys(m.active()) == ["link_angles_stale"]
    assert m.previously_active() == [] and m.record(S) is None and m.record(C) is None


def test_clear_all_forgets_everything_and_a_present_fault_comes_back():
    m = mem(heal_s=0.0)
    m.update(frozenset({S}), 1.0, FRAME)
    m.update(frozenset(), 2.0, {})
    m.update(frozenset({C}), 3.0, FRAME)
    m.clear_all()
    assert m.records() == []
    m.update(frozenset({C}), 4.0, {"again": 1.0})
    (r,) = m.active()
    assert r.defn.key == C and r.occurrences == 1 and r.snapshot == {"again": 1.0}


def test_kept_across_restarts(tmp_path):
    path = tmp_path / "faults.json"
    m = mem(path)
    m.update(frozenset({S}), 1.0, FRAME)
    m.update(frozenset({C}), 2.0, FRAME)  # S present until the restart
    again = mem(path)  # a new operation cycle: what was active is previously active
    assert again.active() == []
    assert keys(again.previously_active()) == [S, C]
    r = again.record(S)
    assert r is not None and r.occurrences == 1 and r.snapshot == FRAME
    assert r.uds_status & Status.CONFIRMED_DTC and r.uds_status & Status.PENDING_DTC
    again.update(frozenset({S}), 0.5, {})
    assert FaultMemory(path).record(S).occurrences == 2
    assert not list(tmp_path.glob(".faults.json.*"))  # written atomically (no leftovers)


def test_bounded_the_oldest_previously_active_makes_room():
    m = mem(max_records=2, heal_s=0.0)
    for t, key in enumerate(("link_angles_stale", S, C)):
        m.update(frozenset({key}), float(t), FRAME)
        m.update(frozenset(), t + 0.5, {})
    assert keys(m.records()) == [S, C]
    m.update(frozenset({S, C}), 10.0, FRAME)
    m.update(frozenset({S, C, "overrun"}), 11.0, FRAME)  # full of active ones: dropped
    assert m.dropped == 1 and len(m.records()) == 2


def test_unknown_keys_are_counted_and_ignored():
    m = mem()
    m.update(frozenset({"not_a_dtc", S}), 1.0, FRAME)
    assert m.unknown_keys == {"not_a_dtc"} and keys(m.active()) == [S]


@pytest.mark.parametrize("text", ["{not json", '{"version": 99}', '{"version": 1}',
                                  '{"version": 1, "seq": 1, "tested_since_clear": true, '
                                  '"records": [{"key": "swing_state_stale"}]}', "[]"])
def test_an_unreadable_file_starts_empty_and_is_replaced(tmp_path, text, caplog):
    path = tmp_path / "faults.json"
    path.write_text(text)
    m = mem(path)
    assert m.records() == [] and "fault memory unreadable" in caplog.text
    m.update(frozenset({S}), 1.0, FRAME)
    assert json.loads(path.read_text())["records"][0]["key"] == S


def test_a_dtc_gone_from_the_table_is_dropped_at_load(tmp_path):
    path = tmp_path / "faults.json"
    m = mem(path)
    m.update(frozenset({S, C}), 1.0, FRAME)
    table = [d for k, d in dtc_by_key().items() if k != C]
    assert keys(FaultMemory(path, table=table).records()) == [S]


def test_a_failed_write_is_reported_not_raised(tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    (folder / "missing").write_text("a file where a folder should be")
    m = mem(folder / "missing" / "x" / "faults.json")
    m.update(frozenset({S}), 1.0, FRAME)
    assert m.write_error and "faults.json" in m.write_error
    assert keys(m.active()) == [S]


def test_thread_safe_under_concurrent_updates_and_reads():
    m = mem(heal_s=0.0)
    errors: list[BaseException] = []

    def writer():
        try:
            for k in range(300):
                m.update(frozenset({S} if k % 2 else {C}), float(k), FRAME)
        except BaseException as exc:  # noqa: BLE001
            errors.append(exc)

    def reader():
        try:
            for _ in range(300):
                m.active(), m.previously_active(), m.status(S)
                m.clear_previously_active()
        except BaseException as exc:  # noqa: BLE001
            errors.append(exc)

    threads = [threading.Thread(target=f) for f in (writer, reader, reader)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors


def test_a_second_cycle_start_without_a_test_changes_nothing(tmp_path):
    """The memory's owner and its feed may both start the cycle: pending stays."""
    path = tmp_path / "faults.json"
    m = mem(path)
    m.update(frozenset({S}), 1.0, FRAME)
    again = FaultMemory(path, heal_s=HEAL)
    again.new_operation_cycle()
    again.new_operation_cycle()
    assert again.status(S) & Status.PENDING_DTC  # failed in the previous cycle
    again.update(frozenset(), 0.0, {})
    again.new_operation_cycle()  # a real new cycle: two without a failure
    again.update(frozenset(), 0.0, {})
    assert not again.status(S) & Status.PENDING_DTC


def test_a_non_finite_freeze_frame_value_is_left_out_and_the_file_written(tmp_path):
    path = tmp_path / "faults.json"
    m = mem(path)
    m.update(frozenset({S}), 1.0, {"omega": float("nan"), "p1": float("inf"), "p2": 3.0})
    assert m.write_error is None
    assert FaultMemory(path).record(S).snapshot == {"p2": 3.0}


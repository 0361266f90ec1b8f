"""hil.telemetry.publisher: non-blocking publisher, drop accounting, events, status, null."""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
import zenoh

from hil.telemetry.publisher import (
    JsonPublisher,
    NullPublisher,
    PlantTruthPublisher,
    TelemetryPublisher,
    key_for,
    to_json,
)
from hil.telemetry.zenoh_config import ZenohOptions, build_config

HERE = Path(__file__).resolve().parent


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def session():
    # an isolated peer: no endpoints at all, multicast off (nothing leaves this process)
    s = zenoh.open(build_config(ZenohOptions()))
    yield s
    s.close()


class BlockingPut:
    """Stands in for a zenoh Publisher whose put blocks until released (a stalled network)."""

    def __init__(self) -> None:
        self.entered = threading.Event()
        self.release = threading.Event()
        self.payloads: list[str] = []

    def put(self, payload: str) -> None:
        self.entered.set()
        assert self.release.wait(30)
        self.payloads.append(payload)


def test_publish_never_blocks_and_drops_are_counted_then_reported(session: Any,
                                                                  monkeypatch) -> None:
    tp = TelemetryPublisher(session, "m1", queue_size=5)
    fake = BlockingPut()
    monkeypatch.setattr(tp, "_publisher", lambda suffix: fake)
    assert tp.publish({"seq": 0}) is True
    assert fake.entered.wait(10)  # the drain thread is now stuck inside put
    results = [tp.publish({"seq": k}) for k in range(1, 101)]  # returns although put blocks
    assert results == [True] * 5 + [False] * 95
    assert tp.dropped == 95 and tp.counters()["queued"] == 5
    fake.release.set()
    assert tp.flush(10)
    assert tp.publish({"seq": 200}) and tp.flush(10)
    sent = [json.loads(p) for p in fake.payloads]
    assert [r["seq"] for r in sent] == [0, 1, 2, 3, 4, 5, 200]
    assert sent[0]["dropped"] == 0  # dequeued before any drop
    assert sent[-1]["dropped"] == 95  # the cumulative count travels in later records
    assert tp.counters()["sent"] == 7
    tp.close()


def test_events_have_their_own_queue(session: Any, monkeypatch) -> None:
    tp = TelemetryPublisher(session, "m1", queue_size=1, event_queue_size=2,
                            clock=lambda: 5.0, wall_clock=lambda: 6.0)
    fake = BlockingPut()
    monkeypatch.setattr(tp, "_publisher", lambda suffix: fake)
    tp.publish({"seq": 0})
    assert fake.entered.wait(10)
    tp.publish({"seq": 1})
    assert tp.publish({"seq": 2}) is False  # record queue full ...
    assert tp.publish_event("fault", reason="stale") is True  # ... an event still gets in
    assert tp.publish_event("state_change", to="SAFE") is True
    assert tp.publish_event("x") is False and tp.dropped_events == 1
    fake.release.set()
    assert tp.flush(10)
    kinds = [json.loads(p).get("kind") for p in fake.payloads]
    assert kinds == [None, "fault", "state_change", None]  # events go first
    ev = json.loads(fake.payloads[1])
    assert ev == {"schema": 1, "seq": 1, "t_mono": 5.0, "t_wall": 6.0, "kind": "fault",
                  "reason": "stale"}
    tp.close()


def test_close_drains_then_refuses(session: Any) -> None:
    tp = TelemetryPublisher(session, "m1")
    for k in range(50):
        tp.publish({"seq": k, "x": float("nan")})
    assert tp.close(timeout_s=10) is True
    assert tp.counters()["sent"] == 50 and tp.dropped == 0
    assert tp.publish({"seq": 99}) is False and tp.dropped == 1
    assert tp.close() is True  # idempotent


class SlowQueryable:
    """A queryable whose try_recv takes 50 ms and which notes an undeclare during one (what
    Zenoh answers with 'Already mutably borrowed')."""

    def __init__(self) -> None:
        self.inside = threading.Event()
        self.busy = False
        self.conflicts: list[str] = []

    def try_recv(self) -> None:
        self.busy = True
        self.inside.set()
        time.sleep(0.05)
        self.busy = False

    def undeclare(self) -> None:
        if self.busy:
            self.conflicts.append("undeclare during try_recv")


def test_close_waits_for_the_drain_thread_to_leave_the_queryable(session: Any) -> None:
    tp = TelemetryPublisher(session, "m1")
    real, fake = tp._queryable, SlowQueryable()
    tp._queryable = fake
    try:
        assert fake.inside.wait(10)  # the drain thread polls it
        assert tp.close(timeout_s=10) is True
    finally:
        real.undeclare()
    assert fake.conflicts == []
    assert tp._queryable is None


def test_status_queryable_answers_provider_dict_plus_counters(session: Any) -> None:
    calls = []

    def provider() -> dict:
        calls.append(1)
        return {"state": "SAFE", "config": {"params": "swing-hil"}, "uptime_s": 3.0}

    tp = TelemetryPublisher(session, "m2", provider)
    replies = list(session.get(key_for("m2", "controller/status"), timeout=5.0))
    tp.close()
    assert len(replies) == 1 and calls == [1]
    sample = replies[0].ok
    assert str(sample.encoding) == "application/json"
    doc = json.loads(sample.payload.to_string())
    assert doc["state"] == "SAFE" and doc["config"] == {"params": "swing-hil"}
    assert doc["machine_id"] == "m2" and doc["schema"] == 1 and "dropped" in doc["telemetry"]


def test_failing_provider_answers_an_error(session: Any) -> None:
    def provider() -> dict:
        raise RuntimeError("boom")

    tp = TelemetryPublisher(session, "m3", provider)
    replies = list(session.get(key_for("m3", "controller/status"), timeout=5.0))
    tp.close()
    assert len(replies) == 1 and replies[0].ok is None
    assert "boom" in replies[0].err.payload.to_string()


def test_records_reach_a_subscriber_as_json_in_process(session: Any) -> None:
    got: list[tuple[str, str, str]] = []
    done = threading.Event()

    def cb(sample: Any) -> None:
        got.append((str(sample.key_expr), str(sample.encoding), sample.payload.to_string()))
        if len(got) == 2:
            done.set()

    sub = session.declare_subscriber("swing-hil/m4/**", cb)
    tp = TelemetryPublisher(session, "m4")
    truth = PlantTruthPublisher(session, "m4")
    assert tp.wait_for_subscriber(timeout_s=5)
    tp.publish({"seq": 1, "omega": float("inf")})
    truth.publish({"m_L": 1200.0})
    assert done.wait(10)
    tp.close()
    truth.close()
    sub.undeclare()
    by_key = {k: (e, json.loads(p)) for k, e, p in got}
    assert by_key["swing-hil/m4/controller/telemetry"] == (
        "application/json", {"seq": 1, "omega": None, "dropped": 0})
    assert by_key["swing-hil/m4/plant/truth"][1]["m_L"] == 1200.0


def test_slow_subscriber_in_another_process_drops_are_counted_not_hidden() -> None:
    """A subscriber that sleeps in its callback: publish() keeps returning, and every record
    the subscriber misses is one the publisher counted as dropped (Zenoh itself drops none)."""
    n = 1500
    port = free_port()
    sub = subprocess.Popen([sys.executable, str(HERE / "telemetry_slow_subscriber.py"),
                            str(port), "test-slow", "0.002"],
                           stdout=subprocess.PIPE, text=True)
    try:
        assert sub.stdout.readline().strip() == "ready"
        cfg = build_config(ZenohOptions(connect=(f"tcp/127.0.0.1:{port}",)))
        tp = TelemetryPublisher.open(cfg, "test-slow", queue_size=8)
        assert tp.wait_for_subscriber(timeout_s=20)
        accepted = sum(tp.publish({"seq": k}) for k in range(n))
        assert tp.flush(60)
        counters = tp.counters()
        tp.publish({"seq": n})  # carries the final drop count
        assert tp.close(timeout_s=30)
        out, _ = sub.communicate(timeout=60)
    finally:
        if sub.poll() is None:
            sub.kill()
    report = json.loads(out.strip().splitlines()[-1])
    assert accepted + counters["dropped"] == n
    assert counters["dropped"] > 0  # the tiny queue overflowed while the subscriber lagged
    seqs = report["seqs"]
    assert seqs[-1] == n and seqs == sorted(seqs)
    assert len(seqs) - 1 == accepted  # everything accepted arrived: no hidden loss
    assert report["last_dropped"] == counters["dropped"]


def test_null_publisher_has_the_same_interface() -> None:
    public = {n for n in dir(TelemetryPublisher) if not n.startswith("_")}
    missing = {n for n in public if not hasattr(NullPublisher, n)}
    assert missing <= {"open", "status", "TELEMETRY", "EVENTS", "STATUS"}
    assert {"publish", "publish_event", "publish_to", "close", "flush", "dropped",
            "counters", "wait_for_subscriber"} <= public - missing
    with NullPublisher() as p:
        assert p.publish({"seq": 1}) and p.publish_event("start") and p.dropped == 0


def test_key_for_rejects_bad_machine_ids() -> None:
    assert key_for("exc-7", "plant/truth") == "swing-hil/exc-7/plant/truth"
    for bad in ("", "a/b", "a*", "x?y"):
        with pytest.raises(ValueError):
            key_for(bad, "controller/telemetry")


def test_to_json_maps_non_finite_to_null() -> None:
    assert json.loads(to_json({"a": float("nan"), "b": [1.0, float("-inf")], "c": 2})) == {
        "a": None, "b": [1.0, None], "c": 2}


def test_queue_size_must_be_positive(session: Any) -> None:
    with pytest.raises(ValueError):
        JsonPublisher(session, "m", queue_size=0)


def test_what_close_could_not_send_is_counted_as_dropped(session: Any, monkeypatch) -> None:
    tp = TelemetryPublisher(session, "m1", queue_size=10)
    fake = BlockingPut()
    monkeypatch.setattr(tp, "_publisher", lambda suffix: fake)
    assert tp.publish({"seq": 0})
    assert fake.entered.wait(10)  # the drain thread is stuck inside put (a stalled link)
    assert tp.publish({"seq": 1}) and tp.publish({"seq": 2})
    assert tp.publish_event("stop", reason="test")
    assert tp.close(timeout_s=0.2) is False
    counters = tp.counters()
    assert counters["dropped"] == 2 and counters["queued"] == 0  # never sent, now counted
    assert counters["dropped_events"] == 1 and tp.dropped == 2
    fake.release.set()  # let the thread finish the put it was in

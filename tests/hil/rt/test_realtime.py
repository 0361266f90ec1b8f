"""hil.rt.realtime: what realtime_setup applies to the calling thread and to the process's
other threads, checked in a fresh interpreter (the settings change the whole process)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

pytestmark = pytest.mark.skipif(not hasattr(os, "sched_setaffinity"), reason="Linux only")

PROBE = textwrap.dedent("""
    import json, os, sys, threading
    from dataclasses import dataclass
    from hil.rt.realtime import realtime_setup

    @dataclass
    class S:
        realtime_priority: int
        cpu: int
        lock_memory: bool = False
        switch_interval_s: float = 0.0

    started, stop = threading.Event(), threading.Event()
    ids = {}
    def helper():
        ids["helper"] = threading.get_native_id()
        started.set()
        stop.wait()
    t = threading.Thread(target=helper, daemon=True)
    t.start()
    started.wait()
    cpu, prio, restore = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3] == "1"
    out = {"interval_before": sys.getswitchinterval()}
    def loop():
        rep = realtime_setup(S(prio, cpu, switch_interval_s=2e-4), "probe")
        out["report"] = rep.as_dict()
        out["loop_cpus"] = sorted(os.sched_getaffinity(0))
        if restore:
            rep.restore()
            out["loop_cpus_restored"] = sorted(os.sched_getaffinity(0))
            out["loop_policy_restored"] = os.sched_getscheduler(0)
    lt = threading.Thread(target=loop)
    lt.start()
    lt.join()
    out["helper_cpus"] = sorted(os.sched_getaffinity(ids["helper"]))
    out["main_cpus"] = sorted(os.sched_getaffinity(threading.get_native_id()))
    out["helper_policy"] = os.sched_getscheduler(ids["helper"])
    out["main_policy"] = os.sched_getscheduler(threading.get_native_id())
    out["interval_after"] = sys.getswitchinterval()
    # a thread started after the set-up, from the main thread, inherits the main thread's CPUs
    late = {}
    lt2 = threading.Thread(target=lambda: late.update(cpus=sorted(os.sched_getaffinity(0))))
    lt2.start()
    lt2.join()
    out["late_cpus"] = late["cpus"]
    stop.set()
    print(json.dumps(out))
""")


def _probe(cpu: int, priority: int = 0, restore: bool = False) -> dict:
    r = subprocess.run([sys.executable, "-c", PROBE, str(cpu), str(priority), str(int(restore))],
                       capture_output=True, text=True, timeout=120, check=True)
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_a_cpu_pins_the_loop_and_every_other_thread_of_the_process() -> None:
    cpu = min(os.sched_getaffinity(0))
    out = _probe(cpu)
    assert out["loop_cpus"] == [cpu]
    assert out["helper_cpus"] == [cpu] and out["main_cpus"] == [cpu]
    assert out["late_cpus"] == [cpu]  # threads started later inherit it
    applied = out["report"]["applied"]
    assert f"pinned to CPU {cpu}" in applied
    assert any(a.startswith(f"2 of 2 other threads pinned to CPU {cpu}") for a in applied), applied


def test_no_cpu_leaves_every_thread_where_it_was() -> None:
    before = sorted(os.sched_getaffinity(0))
    out = _probe(-1)
    assert out["loop_cpus"] == before and out["helper_cpus"] == before
    assert not any("pinned" in a for a in out["report"]["applied"])


def test_priority_puts_the_other_threads_at_the_helper_priority_or_says_why_not() -> None:
    out = _probe(-1, priority=10)
    rep = out["report"]
    if any(r.startswith("SCHED_FIFO 10") for r in rep["refused"]):  # no CAP_SYS_NICE here
        assert out["helper_policy"] == os.SCHED_OTHER
        return
    assert "SCHED_FIFO priority 10" in rep["applied"]
    assert out["helper_policy"] == os.SCHED_FIFO
    assert any("other threads SCHED_FIFO 5" in a for a in rep["applied"]), rep


def test_pinned_helpers_stay_at_normal_priority() -> None:
    """SCHED_FIFO threads of one priority on one CPU never share it: pinned with the loop, the
    helpers stay SCHED_OTHER (the loop pre-empts them; they share what it leaves)."""
    out = _probe(min(os.sched_getaffinity(0)), priority=10)
    if any(r.startswith("SCHED_FIFO 10") for r in out["report"]["refused"]):
        pytest.skip("no CAP_SYS_NICE here")
    assert out["helper_policy"] == os.SCHED_OTHER and out["main_policy"] == os.SCHED_OTHER
    assert not any("SCHED_FIFO 5" in a for a in out["report"]["applied"])


def test_restore_puts_every_thread_back_when_the_loop_ends() -> None:
    """An in-process loop (``hil demo``, a test) must not leave the process and what it starts
    later at SCHED_FIFO on one CPU (seen: the test process after an in-process demo, its
    browser then pinned to one CPU at SCHED_FIFO 5, crawling)."""
    before = sorted(os.sched_getaffinity(0))
    cpu = min(before)
    out = _probe(cpu, priority=10, restore=True)
    assert out["loop_cpus"] == [cpu]
    assert out["loop_cpus_restored"] == before
    assert out["helper_cpus"] == before and out["main_cpus"] == before
    assert out["late_cpus"] == before
    assert out["helper_policy"] == os.SCHED_OTHER and out["main_policy"] == os.SCHED_OTHER
    assert out["loop_policy_restored"] == os.SCHED_OTHER
    assert out["interval_after"] == out["interval_before"]

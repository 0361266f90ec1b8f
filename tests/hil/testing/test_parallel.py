"""Rig tests in parallel (pytest-xdist, ``-n 2``) do not share a bus: four user tests, each
a different payload step, run on two workers; each rig is on a channel of its own, each
controller received its own plant's frames only (its measured omega is its plant's, to the
DBC's resolution, and no frame was rejected: two plants on one channel would interleave
their alive counters), and when the session ends no channel folder and no worker process is
left (by pid; a zombie counts as left)."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from hil.can.udsbus import bus_root

#: the payload steps of the four tests [1000 kg]
DELTAS = (0.5, 1.0, 2.0, 3.0)

USER_TESTS = '''
import json, os
from pathlib import Path

import numpy as np
import pytest

OMEGA_LSB = 1e-4  # SWING_STATE omega's resolution in the DBC [rad/s]


@pytest.mark.hil(duration_s=1.5, sensors="ideal")
@pytest.mark.parametrize("delta", DELTAS)
def test_payload_step(rig, delta):
    rig.payload_step(at=0.5, delta_1000kg=delta)
    rig.expect_state("ACTIVE", throughout=(0.1, 1.5))
    rig.expect_no_reject()
    t, w, w_meas = rig.signal("t"), rig.signal("omega"), rig.signal("omega_meas")
    ok = np.isfinite(w_meas)
    # the controller measured its own plant: omega as SWING_STATE carries it
    assert np.max(np.abs(w_meas[ok] - w[ok])) <= OMEGA_LSB / 2 + 1e-9
    Path(f"run-{delta}.json").write_text(json.dumps({
        "pid": os.getpid(), "channel": rig.channel,
        "worker": os.environ.get("PYTEST_XDIST_WORKER"),
        "omega_after": [float(x) for x in w[(t > 0.5) & ok][::20]]}))
'''


def _gone(pid: int) -> bool:
    """No such process: ended and reaped (a zombie, state Z, is still there)."""
    return not Path(f"/proc/{pid}").exists()


@pytest.mark.slow
def test_four_rig_tests_on_two_workers(pytester: pytest.Pytester) -> None:
    pytest.importorskip("xdist")
    pytester.makepyfile(USER_TESTS.replace("DELTAS", repr(DELTAS)))
    result = pytester.runpytest_subprocess("-p", "swing_hil", "-p", "no:cacheprovider",
                                           "-p", "no:randomly", "-n", "2",
                                           "--junitxml=junit.xml", timeout=600)
    result.assert_outcomes(passed=len(DELTAS))
    runs = [json.loads((pytester.path / f"run-{d}.json").read_text()) for d in DELTAS]
    channels = [p.get("value") for p in ET.parse(pytester.path / "junit.xml").getroot().iter(
        "property") if p.get("name") == "hil_rig"]
    assert sorted(channels) == sorted(r["channel"] for r in runs)
    assert len(set(channels)) == len(DELTAS), channels
    # both workers ran rigs at once, each its own channel (the worker in its name)
    assert {r["worker"] for r in runs} == {"gw0", "gw1"}, runs
    assert all(r["worker"] in r["channel"] for r in runs), runs
    # the four plants differed (a payload step each): a shared bus would have been seen
    after = [tuple(r["omega_after"]) for r in runs]
    assert len(set(after)) == len(DELTAS)
    for ch in channels:
        assert not (bus_root() / ch).exists(), ch
    assert [r["pid"] for r in runs if not _gone(r["pid"])] == []

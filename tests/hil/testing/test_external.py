"""The rig's external mode (hil/testing/external.py): the controller is an ECU on the bus,
here an independent ``hil controller`` process the module starts on a swinghil channel of its
own (one process for the module, reused by every run, as a bench's ECU is); the rig runs only
the plant and observes the ECU from the bus: its CTRL_STATUS state in the series and the
events, its fault memory through UDS (udsoncan over can-isotp). The expectations come from
the fault policy (docs/faults.md: a dropped SWING_STATE is stale after 3 cycles and the
service goes SAFE), with bounds wide enough for a loaded host's real time."""

from __future__ import annotations

import json
import logging
import os
import shutil
import subprocess
import time
from collections.abc import Iterator

import numpy as np
import pytest

from hil.can.codec import Codec
from hil.can.udsbus import bus_root
from hil.common.child import hil_command
from hil.testing.rig import Rig, RigConfig, RigError
from hil.testing.tap import BusMonitor
from tests.hil.processes import stop

pytestmark = [pytest.mark.realtime, pytest.mark.slow]

DROP_AT_S, DROP_S = 2.0, 0.3  #: SWING_STATE dropped by the plant [s]
STEP_AT_S, STEP_W = 3.0, 0.2  #: the operator's lever step [s], [rad/s]
DURATION_S = 3.5
#: how soon after the drop the ECU must say SAFE here [s]: stale after 3 cycles (15 ms) on a
#: quiet host; the plant process and the ECU share two loaded CPUs with other jobs
SAFE_WITHIN_S = 0.5
#: how long the ECU process may take to send its first CTRL_STATUS [s] (imports, kernels)
ECU_START_S = 120.0


@pytest.fixture(scope="module")
def ecu() -> Iterator[str]:
    """A ``hil controller`` on a swinghil channel of this module's; yields the channel."""
    channel = f"ecu-{os.getpid()}-{os.environ.get('PYTEST_XDIST_WORKER', 'main')}"
    proc = subprocess.Popen(
        hil_command("controller", "--interface", "swinghil", "--channel", channel,
                    "--no-telemetry", "--log-level", "WARNING"),
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    monitor = BusMonitor("swinghil", channel, max_frames=1000)
    status = Codec().frame_id("CTRL_STATUS")
    try:
        monitor.start()
        deadline = time.monotonic() + ECU_START_S
        while not any(f[1] == status for f in monitor.frames):
            assert proc.poll() is None, f"hil controller exited with {proc.returncode}"
            assert time.monotonic() < deadline, "hil controller sent no CTRL_STATUS"
            time.sleep(0.1)
        monitor.close()
        yield channel
    finally:
        monitor.close()
        stop(proc, timeout_s=30)
        shutil.rmtree(bus_root() / channel, ignore_errors=True)


@pytest.fixture(scope="module")
def rig(ecu: str) -> Iterator[Rig]:
    """One external run: neutral lever (so the ECU may recover from SAFE) until a step."""
    r = Rig(RigConfig(mode="external", channel=ecu, duration_s=DURATION_S))
    r.operator([(0.0, 0.0), (STEP_AT_S, STEP_W)])
    r.inject("drop:SWING_STATE", at=DROP_AT_S, duration=DROP_S)
    r.run()
    yield r
    r.close()


def test_the_ecus_state_from_its_ctrl_status(rig: Rig) -> None:
    assert rig.metrics["complete"] and rig.metrics["mode"] == "external"
    t, names = rig.states
    assert t[0] == 0.0 and abs(t[-1] - DURATION_S) < 0.01
    assert set(names) <= {"INIT", "ACTIVE", "SAFE", "FAULT", "?"}
    t_safe = rig.expect_state("SAFE", after=DROP_AT_S, within_s=SAFE_WITHIN_S)
    # the event of that change carries the fault bits of the CTRL_STATUS that showed it
    reasons = [f["reason"] for te, k, f in rig.events if k == "state" and f["new"] == "SAFE"
               and abs(te - t_safe) <= rig.observed.dt_s]
    assert reasons == [] or "SWING_STATE stale" in reasons[0] or t_safe == DROP_AT_S, reasons


def test_the_plants_truth_is_the_series(rig: Rig) -> None:
    t, w = rig.signal("t"), rig.signal("omega_input")
    assert np.all(w[t < STEP_AT_S - 0.05] == 0.0)
    assert np.allclose(w[t > STEP_AT_S + 0.05], STEP_W, atol=1e-4)
    # the plant's own frames dropped on its side: SWING_STATE missing from the bus
    fid = Codec().frame_id("SWING_STATE")
    times = np.array([f[0] for f in rig.observed.frames if f[1] == fid])
    inside = (times > DROP_AT_S + 0.01) & (times < DROP_AT_S + DROP_S - 0.01)
    assert not inside.any() and (times < DROP_AT_S).any() and (times > DROP_AT_S + DROP_S).any()


def test_the_fault_memory_through_uds(rig: Rig) -> None:
    rig.expect_dtc("swing_state_stale", after=DROP_AT_S)
    row = rig.dtcs["swing_state_stale"]
    assert (row["spn"], row["fmi"], row["uds_dtc"]) == (520192, 9, "0xFE0009")
    # cleared by the rig once the ECU saw fresh inputs: the memory is this run's
    assert 0.0 <= rig.metrics["fault_memory_cleared_at_s"] < DROP_AT_S
    assert rig.metrics["dtc_polls"] > 0 and rig.metrics["uds_error"] is None
    # the poller quieted udsoncan's loggers only while it ran: the session logs as before
    assert logging.getLogger("UdsClient").level == logging.NOTSET


def test_what_the_bus_does_not_show_is_a_rig_error(rig: Rig, ecu: str) -> None:
    with pytest.raises(RigError, match="not observable in mode 'external'"):
        rig.expect_signal("e_w", abs_max=1e-3)
    fresh = Rig(RigConfig(mode="external", channel=ecu))
    try:
        with pytest.raises(RigError, match=r"VALVE_CMD.*mode 'external'"):
            fresh.inject("drop:VALVE_CMD", at=1.0, duration=0.1)
        with pytest.raises(RigError, match="mode 'external'"):
            fresh.send_frame(1.0, 0x1ABCDE, b"\x01")
    finally:
        fresh.close()
    with pytest.raises(RigError, match="mode 'external' needs the bus channel"):
        RigConfig(mode="external")


def test_no_ecu_on_the_channel_says_so(tmp_path) -> None:
    with Rig(RigConfig(mode="external", channel=f"no-ecu-{os.getpid()}", duration_s=0.5),
             folder=tmp_path) as r, pytest.raises(RigError,
                                                  match=r"no CTRL_STATUS .* is the controller"):
        r.run()
    shutil.rmtree(bus_root() / f"no-ecu-{os.getpid()}", ignore_errors=True)


USER_TEST = '''
import pytest

def test_on_the_ecu(rig):
    assert rig.config.mode == "external"
    rig.operator([(0.0, 0.0)])
    rig.inject("drop:SWING_STATE", at=1.5, duration=0.3)
    rig.expect_state("SAFE", after=1.5, within_s=0.5)
    rig.expect_dtc("swing_state_stale", after=1.5)
    # the ECU's reject counters from its CTRL_STATUS (a loaded host may lose frames: not
    # asserted to be zero here)
    assert set(rig.observed.rejects) == {"crc", "counter", "out_of_range", "length"}
'''


def test_the_plugin_option(ecu: str, pytester: pytest.Pytester) -> None:
    """``--hil-mode external --hil-channel CH``: a user's test on the ECU, as is, with its
    report (the figure of what it asserted on, the metrics, the CAN log with the ECU's
    frames and the UDS exchange)."""
    pytester.makepyfile(USER_TEST)
    result = pytester.runpytest_inprocess(
        "-p", "swing_hil", "-p", "no:cacheprovider", "-p", "no:xdist", "--hil-mode",
        "external", "--hil-interface", "swinghil", "--hil-channel", ecu,
        "--hil-report", "rep")
    result.assert_outcomes(passed=1)
    metrics = json.loads(next((pytester.path / "rep").rglob("metrics.json")).read_text())
    assert metrics["outcome"] == "passed" and len(metrics["checks"]) == 2
    import can

    ids = {m.arbitration_id for m in can.ASCReader(next((pytester.path / "rep").rglob("can.asc")))}
    codec = Codec()
    assert {codec.frame_id("CTRL_STATUS"), codec.frame_id("VALVE_CMD"), 0x18DA21F1,
            0x18DAF121} <= ids  # the UDS request and response ids (docs/spec/uds.md)

"""The rig's stimuli and observations (hil/testing/rig.py), on one lockstep run with all of
them at once, each checked where the plant and the bus show it: the operator profile in the
series' omega_input, a slope step in the gravity torque, a dropped VALVE_CMD missing on the
bus, a raw frame with a broken CRC rejected by the controller as a CRC error."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.can.codec import Codec
from hil.testing.expect import HilAssertionError
from hil.testing.rig import Rig, RigConfig, RigError

RAW_AT_S = 1.0
DROP_VALVE = (1.2, 0.1)  #: VALVE_CMD dropped on the controller's side [s]
SLOPE_AT_S, SLOPE_DEG = 1.5, 5.0


@pytest.fixture(scope="module")
def rig() -> Rig:
    codec = Codec()
    r = Rig(RigConfig(duration_s=2.0))
    r.operator([(0.0, 0.0), (0.5, 0.3), (1.5, 0.3)], interpolation="linear")
    r.slope_step(at=SLOPE_AT_S, slope_deg=SLOPE_DEG)
    r.inject("drop:VALVE_CMD", at=DROP_VALVE[0], duration=DROP_VALVE[1])
    # a SWING_STATE with its CRC byte flipped: the controller must reject it as a CRC error
    good = codec.encode("SWING_STATE", {"omega": 0.0, "theta": 0.0})
    bad = bytearray(good.data)
    bad[-1] ^= 0xFF
    r.send_frame(RAW_AT_S, good.arbitration_id, bytes(bad))
    r.send_frame(RAW_AT_S, 0x1ABCDE, b"\x01\x02")  # a foreign identifier
    r.run()
    yield r
    r.close()


def test_the_operator_profile_is_what_the_plant_sends(rig: Rig) -> None:
    t, w = rig.signal("t"), rig.signal("omega_input")
    for at, want in ((0.25, 0.15), (1.0, 0.3), (1.9, 0.3)):
        i = int(np.argmin(np.abs(t - at)))
        # OPERATOR_CMD every 20 ms: the value the controller holds is at most 20 ms old
        assert w[i] == pytest.approx(want, abs=0.3 * 0.02 / 0.5 + 1e-4), (at, w[i])


def test_a_slope_step_brings_gravity(rig: Rig) -> None:
    t, tg = rig.signal("t"), rig.signal("T_g")
    assert np.all(tg[t < SLOPE_AT_S - 0.01] == 0.0)
    assert np.all(np.abs(tg[t > SLOPE_AT_S + 0.01]) > 0.0)


def test_a_dropped_valve_cmd_is_missing_on_the_bus(rig: Rig) -> None:
    fid = Codec().frame_id("VALVE_CMD")
    times = np.array([f[0] for f in rig.observed.frames if f[1] == fid and f[4] == "rx"])
    a, d = DROP_VALVE
    assert not np.any((times > a + 1e-6) & (times < a + d - 1e-6))
    assert np.any(times < a) and np.any(times > a + d)
    rig.expect_state("ACTIVE", throughout=(0.5, 2.0))  # the controller cannot see it


def test_a_raw_frame_with_a_bad_crc_is_rejected(rig: Rig) -> None:
    assert rig.observed.rejects["crc"] == 1
    assert rig.observed.rejects["unknown_id"] >= 1
    with pytest.raises(HilAssertionError) as err:
        rig.expect_no_reject()
    msg = str(err.value)
    assert "the controller rejected 1 frame(s) (crc 1)" in msg, msg
    t = float(msg.split("by t = ")[1].split(" s")[0])
    # CTRL_STATUS goes every 50 ms and on change: the count shows by the next one
    assert RAW_AT_S <= t <= RAW_AT_S + 0.05 + 1e-9, msg


def test_series_as_arrays_and_a_dataframe(rig: Rig) -> None:
    cols = rig.series
    assert {"t", "e_w", "omega", "p1", "p2", "state", "i_a_mA"} <= set(cols)
    n = len(cols["t"])
    assert n == round(2.0 / 0.005) + 1 and all(len(v) == n for v in cols.values())
    pd = pytest.importorskip("pandas")
    df = rig.dataframe()
    assert isinstance(df, pd.DataFrame) and df.index.name == "t" and len(df) == n
    assert math.isclose(df["e_w"].abs().max(), float(np.nanmax(np.abs(cols["e_w"]))))


def test_errors_name_the_call_and_what_to_do(rig: Rig) -> None:
    with pytest.raises(RigError, match="has run already"):
        rig.inject("drop:SWING_STATE", at=1.0, duration=0.1)
    with pytest.raises(RigError, match=r"not in the run's time series.*did you mean 'e_w'"):
        rig.signal("e_ww")
    fresh = Rig(RigConfig(duration_s=1.0))
    try:
        with pytest.raises(RigError, match="give at= and duration="):
            fresh.inject("drop:SWING_STATE")
        with pytest.raises(RigError, match="allowed"):
            fresh.inject("explode", at=0.5, duration=0.1)
        fresh.inject("drop:NO_SUCH_FRAME", at=0.5, duration=0.1)
        with pytest.raises(RigError, match="'NO_SUCH_FRAME' is not in the DBC"):
            fresh.run()
    finally:
        fresh.close()
    with pytest.raises(RigError, match="rig mode 'fast'"):
        RigConfig(mode="fast")


#: the real-time test's raw frame [s of plant time], and how late it may go out on the plant's
#: clock [s] (the rig reads the plant's clock off its frames on the bus, about a period late;
#: on a loaded host its thread wakes later still)
RT_RAW_AT_S, RT_RAW_LATE_S = 0.5, 0.2


@pytest.mark.realtime
def test_a_realtime_rig_observes_on_the_plant_clock() -> None:
    """Real time: the plant in its own process; the service's events and the bus monitor's
    frames are mapped onto the plant's clock like the series: every state change of the
    series is an event at the same time (within a tick) and shows in CTRL_STATUS, which is
    sent on change, by the next tick. A 100 ms drop of SWING_STATE makes at least one SAFE
    whatever the machine's load does to the loop, and its DTC in the fault memory; a raw
    frame with a broken CRC goes out near its time and is rejected."""
    codec = Codec()
    good = codec.encode("SWING_STATE", {"omega": 0.0, "theta": 0.0})
    bad = bytearray(good.data)
    bad[-1] ^= 0xFF  # its CRC byte flipped: the controller must reject it as a CRC error
    with Rig(RigConfig(duration_s=1.5, mode="realtime")) as r:
        r.inject("drop:SWING_STATE", at=1.0, duration=0.1)
        r.send_frame(RT_RAW_AT_S, good.arbitration_id, bytes(bad))
        t, st = r.signal("t"), r.signal("state")
        dt = r.run().dt_s
        changes = [(float(t[i]), int(st[i])) for i in range(1, len(t)) if st[i] != st[i - 1]]
        assert any(new == 2 for _, new in changes), changes
        events = [(te, f["new"]) for te, k, f in r.events if k == "state"]
        status = [(s["t"], int(s["state"])) for s in r.ctrl_status]
        for tc, new in changes:
            name = ("INIT", "ACTIVE", "SAFE", "FAULT")[new]
            assert any(abs(te - tc) <= 2 * dt and n == name for te, n in events), (
                tc, name, events)
            assert any(tc - dt <= ts <= tc + 2 * dt and v == new for ts, v in status), (
                tc, new, status[:5])
        assert r.metrics["plant_in_own_process"] is True
        # the raw frame: on the bus near its time on the plant's clock, rejected by CRC
        sent = [f[0] for f in r.observed.frames if f[3] == bytes(bad)]
        assert len(sent) == 1 and RT_RAW_AT_S - dt <= sent[0] <= RT_RAW_AT_S + RT_RAW_LATE_S, sent
        assert r.observed.rejects["crc"] == 1 and r.metrics["raw_frames_sent"] == 1
        # the fault memory, fed off the tick thread as the gateway's is: the drop's DTC
        r.expect_dtc("swing_state_stale", after=1.0)
        row = r.dtcs["swing_state_stale"]
        assert row["occurrences"] >= 1 and row["first_t_s"] <= row["last_t_s"] <= 1.5

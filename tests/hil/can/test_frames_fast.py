"""The per-tick helpers of hil/can/frames.py against their plain definitions: the measurement
built positionally, and CTRL_STATUS values built again only on a change."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from controller.types import Measurement
from hil.can import frames
from hil.can.codec import REASONS, Frame

FLOATS = st.floats(allow_nan=False, allow_infinity=False, width=32)


@settings(max_examples=100, deadline=None)
@given(v=st.lists(FLOATS, min_size=9, max_size=9), t=FLOATS)
def test_measurement_is_the_keyword_built_one(v: list[float], t: float) -> None:
    latest = {
        "SWING_STATE": Frame("SWING_STATE", {"omega": v[0], "theta": v[1]}, 0.0, 1),
        "MOTOR_PRESSURES": Frame("MOTOR_PRESSURES", {"p1": v[2], "p2": v[3], "Ps": v[4]},
                                 0.0, 2),
        "LINK_ANGLES": Frame("LINK_ANGLES", {"q1": v[5], "q2": v[6], "q3": v[7]}, 0.0, 3),
        "OPERATOR_CMD": Frame("OPERATOR_CMD", {"omega_input": v[8], "enable": 1}, 0.0, 4),
    }
    m = frames.measurement(latest, t)
    ref = Measurement(t=t, omega=v[0], p1=v[2], p2=v[3], Ps=v[4], q=(v[5], v[6], v[7]),
                      omega_input=v[8])
    assert type(m) is Measurement and m == ref and hash(m) == hash(ref)


STATUS_ARGS = st.tuples(
    st.integers(0, 3), st.integers(0, (1 << 21) - 1), st.integers(0, 300),
    st.dictionaries(st.sampled_from(REASONS), st.integers(0, 100)),
    st.integers(0, 100), st.booleans())


@settings(max_examples=100, deadline=None)
@given(calls=st.lists(st.one_of(STATUS_ARGS, st.just(None)), min_size=1, max_size=30))
def test_status_values_cache_equals_a_fresh_build(calls: list) -> None:
    """A sequence of calls, some repeating the one before (None), each equal to
    status_values of its arguments."""
    cache = frames.StatusValues()
    last = None
    for args in calls:
        args = args or last or (0, 0, 0, {}, 0, False)
        state, faults, overruns, rejects, clipped, slow = args
        got = cache(state, faults, overruns, dict(rejects), clipped,
                    test_slow_fault_reaction=slow)
        assert got == frames.status_values(state, faults, overruns, rejects, clipped,
                                           test_slow_fault_reaction=slow)
        last = args


def test_status_values_cache_repeats_the_same_dict_until_a_change() -> None:
    cache = frames.StatusValues()
    a = cache(1, 0, 0, {"crc": 1}, 0)
    assert cache(1, 0, 0, {"crc": 1}, 0) is a
    b = cache(1, 0, 0, {"crc": 2}, 0)
    assert b is not a and b["rej_crc"] == 2
    assert cache(1, 0, 1, {"crc": 2}, 0)["overruns"] == 1

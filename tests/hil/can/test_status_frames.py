"""CTRL_STATUS and CTRL_HEALTH encoded from a values tuple (Sender.encode_args), with the frame
of a counter value sent before reused while the values repeat: every frame byte for byte the
dict path's and cantools', over changing and repeating values, every flag and counter wraps."""

from __future__ import annotations

import itertools

import pytest

from hil.can import frames
from hil.can.codec import Codec
from tests.hil.can.test_codec_layout import cantools_payload

STATUS = tuple(Codec().db.spec("CTRL_STATUS").signal_map)
HEALTH = tuple(Codec().db.spec("CTRL_HEALTH").signal_map)


def _status_cases() -> list[dict[str, float]]:
    """Values of every flag alone, every state, saturated and middle counters, each repeated
    past a counter wrap, and changes between them."""
    cases = []
    rejects = {"crc": 3, "counter_repeat": 2, "counter_jump": 1, "out_of_range": 70,
               "length": 20}
    for bit in range(len(frames.FAULT_NAMES)):
        cases.append(frames.status_values(1, 1 << bit, 0, {}, 0))
    for state, overruns, clipped, slow in itertools.product(range(4), (0, 7, 300),
                                                            (0, 5, 100), (False, True)):
        cases.append(frames.status_values(state, 0b1010_0000_0101, overruns, rejects, clipped,
                                          test_slow_fault_reaction=slow))
    return cases


def _health_cases() -> list[dict[str, float]]:
    cases = []
    for k, name in enumerate(frames.HEALTH_FAULT_NAMES):
        cases.append(frames.health_values(k % 4, frames.ALL_FAULT_BITS[name], 0, 0, 0, 0, 0,
                                          0x21))
    for bus_state, rx, tx, full in itertools.product(range(4), (0, 128, 300), (-1, 255),
                                                     (0, 80)):
        cases.append(frames.health_values(bus_state, frames.FAULT_BUS_OFF, rx, tx, 9, full, 70,
                                          254))
    return cases


@pytest.mark.parametrize(("name", "order", "cases"), [
    ("CTRL_STATUS", STATUS, _status_cases()), ("CTRL_HEALTH", HEALTH, _health_cases())])
def test_status_frames_by_args_are_the_dict_paths_and_cantools(
        name: str, order: tuple[str, ...], cases: list[dict[str, float]]) -> None:
    by_dict, by_args = Codec(), Codec()
    by_args.sender.reuse_frames((name,))  # as the service does
    counter = 0
    for k, values in enumerate(cases):
        args = tuple(values[s] for s in order)  # one tuple object per case, as the service
        for _ in range(1 + (k % 3) * 9):  # once, 10 or 19 times: past a counter wrap
            want = by_dict.encode(name, values, clip=True)
            got = by_args.sender.encode_args(name, args, clip=True)
            assert bytes(got.data) == bytes(want.data) == cantools_payload(name, values,
                                                                           counter)
            assert (got.arbitration_id, got.dlc, got.is_extended_id, got.is_rx) == (
                want.arbitration_id, want.dlc, want.is_extended_id, False)
            counter = (counter + 1) % 16
        # an equal tuple that is another object, after the repeats: the same frames
        again = by_args.sender.encode_args(name, tuple(list(args)), clip=True)
        assert bytes(again.data) == cantools_payload(name, values, counter)
        by_dict.encode(name, values, clip=True)
        counter = (counter + 1) % 16
    assert by_args.sender.clipped_frames[name] == by_dict.sender.clipped_frames[name] == 0


def test_a_repeat_builds_no_frame_once_each_counter_value_was_sent(monkeypatch) -> None:
    """Steady state: after one round of the 16 counter values, the same values cost a
    comparison and a lookup (no payload, no CRC); new values build again, the table holds at
    most one frame per counter value; a message without reuse (VALVE_CMD) keeps nothing."""
    codec = Codec()
    codec.sender.reuse_frames(("CTRL_STATUS",))
    spec = codec.db.spec("CTRL_STATUS")
    crcs: list[bytes] = []
    real_crc, real_payload = spec.crc_of, spec.payload_of
    payloads: list[tuple] = []

    def crc_of(buf):  # type: ignore[no-untyped-def]
        crcs.append(bytes(buf))
        return real_crc(buf)

    def payload_of(*args):  # type: ignore[no-untyped-def]
        payloads.append(args)
        return real_payload(*args)

    monkeypatch.setattr(spec, "crc_of", crc_of)
    monkeypatch.setattr(spec, "payload_of", payload_of)
    values = frames.status_values(1, 0, 0, {}, 0)
    args = tuple(values[s] for s in STATUS)
    first = [bytes(codec.sender.encode_args("CTRL_STATUS", args).data) for _ in range(16)]
    assert len(crcs) == 16 and len(payloads) == 1
    second = [bytes(codec.sender.encode_args("CTRL_STATUS", args).data) for _ in range(16)]
    assert second == first and len(crcs) == 16 and len(payloads) == 1  # nothing built again
    changed = tuple(values[s] if s != "overruns" else 1 for s in STATUS)
    codec.sender.encode_args("CTRL_STATUS", changed)
    assert len(crcs) == 17 and len(payloads) == 2
    for _ in range(40):
        codec.sender.encode_args("CTRL_STATUS", changed)
    assert len(codec.sender._frames["CTRL_STATUS"][2]) == 16 and len(payloads) == 2
    assert bytes(codec.sender.encode_args("CTRL_STATUS", args).data) == first[9]  # (counter 9)
    codec.sender.encode_args("VALVE_CMD", (1.0, 0.0, 1))
    assert "VALVE_CMD" not in codec.sender._frames


def test_a_retracted_frame_goes_again_with_its_counter_and_a_list_is_never_kept() -> None:
    codec = Codec()
    codec.sender.reuse_frames(("CTRL_HEALTH",))
    values = frames.health_values(0, 0, 0, 0, 0, 0, 0, 0x21)
    args = tuple(values[s] for s in HEALTH)
    a = bytes(codec.sender.encode_args("CTRL_HEALTH", args).data)
    codec.sender.retract("CTRL_HEALTH")
    assert bytes(codec.sender.encode_args("CTRL_HEALTH", args).data) == a
    # a list that changes between two calls is encoded from what it holds at each call
    as_list = list(args)
    codec.sender.encode_args("CTRL_HEALTH", as_list)  # type: ignore[arg-type]
    as_list[HEALTH.index("rx_err")] = 200
    got = codec.sender.encode_args("CTRL_HEALTH", as_list)  # type: ignore[arg-type]
    assert bytes(got.data) == cantools_payload(
        "CTRL_HEALTH", dict(zip(HEALTH, as_list, strict=True)), 2)


def test_status_values_in_order_is_the_dict_in_the_dbcs_order_and_one_object() -> None:
    cache = frames.StatusValues(STATUS)
    rejects = {"crc": 1}
    a = cache(1, frames.FAULT_INPUT_DELAY, 2, rejects, 0)
    assert a == tuple(frames.status_values(1, frames.FAULT_INPUT_DELAY, 2, rejects, 0)[s]
                      for s in STATUS)
    assert cache(1, frames.FAULT_INPUT_DELAY, 2, dict(rejects), 0) is a
    b = cache(1, frames.FAULT_INPUT_DELAY, 3, rejects, 0)
    assert b is not a and b[STATUS.index("overruns")] == 3

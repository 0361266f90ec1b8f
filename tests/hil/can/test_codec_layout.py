"""The codec's compiled layout against cantools' own encode and decode: every message of the
DBC, random values (in range, out of range, on the edges, +-inf), clipped and not, and a
repeat of the last values (which reuses the payload) against a fresh encode."""

from __future__ import annotations

import math

import can
import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dbc import DEFAULT_DBC
from hil.can.codec import Codec, EncodeRangeError
from hil.can.e2e import crc8_continue, crc8_j1850, crc8_of_prefix

CANTOOLS = cantools.database.load_file(str(DEFAULT_DBC))
CODEC = Codec()
NAMES = tuple(CODEC.message_names)
DATA_SIGNALS = {n: CODEC.signal_names(n) for n in NAMES}


def _value(name: str, signal: str) -> st.SearchStrategy[float]:
    s = CODEC.signal(name, signal)
    span = s.maximum - s.minimum
    return st.one_of(
        st.floats(s.minimum, s.maximum),
        st.floats(s.minimum - span, s.maximum + span),
        st.integers(s.raw_min, s.raw_max).map(s.to_phys),
        st.sampled_from([s.minimum, s.maximum, math.inf, -math.inf,
                         s.to_phys(s.raw_min) - s.scale, s.to_phys(s.raw_max) + s.scale]),
    )


@st.composite
def message_values(draw: st.DrawFn) -> tuple[str, dict[str, float]]:
    name = draw(st.sampled_from(NAMES))
    return name, {sig: draw(_value(name, sig)) for sig in DATA_SIGNALS[name]}


def cantools_payload(name: str, values: dict[str, float], counter: int) -> bytes:
    """The payload as cantools encodes it: its own scaling of every in-range value (an
    out-of-range one at the bound of its raw grid), the counter, and the CRC of the DBC's
    comment over the data ID and the payload."""
    m = CANTOOLS.get_message_by_name(name)
    raw: dict[str, int] = {s.name: 0 for s in m.signals}
    for sig in m.signals:
        if sig.name not in values:
            continue
        spec = CODEC.signal(name, sig.name)
        v = values[sig.name]
        if v == math.inf:
            raw[sig.name] = spec.raw_max
            continue
        if v == -math.inf:
            raw[sig.name] = spec.raw_min
            continue
        r = int(sig.conversion.numeric_scaled_to_raw(v))
        raw[sig.name] = min(max(r, spec.raw_min), spec.raw_max)
    if CODEC.is_protected(name):
        raw["Counter"] = counter
    data = bytearray(m.encode(raw, scaling=False, strict=False))
    if CODEC.is_protected(name):
        data_id = CODEC.data_id(name)
        data[-1] = crc8_j1850(bytes([data_id & 0xFF, data_id >> 8]) + bytes(data[:-1]))
    return bytes(data)


@settings(max_examples=400, deadline=None)
@given(mv=message_values(), counter=st.integers(0, 15))
def test_encode_equals_cantools(mv: tuple[str, dict[str, float]], counter: int) -> None:
    name, values = mv
    tx = Codec()
    msg = tx.encode(name, values, clip=True, counter=counter)
    assert bytes(msg.data) == cantools_payload(name, values, counter)
    assert msg.dlc == CODEC.length(name) and msg.arbitration_id == CODEC.frame_id(name)
    decoded = CANTOOLS.decode_message(msg.arbitration_id, bytes(msg.data),
                                      decode_choices=False)
    for sig, v in values.items():
        assert decoded[sig] == pytest.approx(CODEC.quantize(name, {sig: v})[sig], abs=1e-9)


@settings(max_examples=200, deadline=None)
@given(mv=message_values(), repeats=st.integers(2, 4))
def test_a_repeat_of_the_last_values_is_a_fresh_encode(mv: tuple[str, dict[str, float]],
                                                        repeats: int) -> None:
    """The payload reused for the same values: the same frames and clip counts as encodes
    that each start afresh (a new Sender per frame, its counter forced)."""
    name, values = mv
    tx = Codec()
    for k in range(repeats):
        msg = tx.encode(name, dict(values), clip=True)
        fresh = Codec()
        ref = fresh.encode(name, values, clip=True, counter=k)
        assert bytes(msg.data) == bytes(ref.data)
        assert tx.clipped[name] == {s: n * (k + 1) for s, n in fresh.clipped[name].items()}
        assert tx.sender.clipped_frames[name] == fresh.sender.clipped_frames[name] * (k + 1)
        assert tx.clipped_total == fresh.clipped_total * (k + 1)


def test_the_reused_payload_follows_changes_and_clip_mode() -> None:
    tx, rx = Codec(), Codec()
    values = {"i_a": 1500.0, "i_b": 10.0, "enable": 1}
    tx.encode("VALVE_CMD", values, clip=True)
    with pytest.raises(EncodeRangeError, match="i_a"):  # clipped before: refused unclipped
        tx.encode("VALVE_CMD", values)
    values["i_a"] = 20.0  # the caller's dict changed after the encode: a new payload
    frame = rx.decode(tx.encode("VALVE_CMD", values, clip=True), 0.0)
    assert frame is not None and frame.values == {"i_a": 20.0, "i_b": 10.0, "enable": 1}
    assert tx.clipped["VALVE_CMD"]["i_a"] == 1


@settings(max_examples=50, deadline=None)
@given(frames=st.lists(st.tuples(st.sampled_from([*NAMES, "unknown"]),
                                 st.binary(min_size=0, max_size=8), st.booleans()),
                       max_size=40))
def test_reject_totals_are_the_sums_over_the_messages(
        frames: list[tuple[str, bytes, bool]]) -> None:
    """The totals CTRL_STATUS reads, kept as rejects are counted, against summing every
    message's counters."""
    rx = Codec()
    for k, (name, data, remote) in enumerate(frames):
        fid = 0x123 if name == "unknown" else CODEC.frame_id(name)
        rx.decode(can.Message(arbitration_id=fid, is_extended_id=name != "unknown", data=data,
                              is_remote_frame=remote, check=False), 0.005 * k)
    sums = dict.fromkeys(rx.reject_totals(), 0)
    for per in rx.rejects.values():
        for reason, n in per.items():
            sums[reason] += n
    assert rx.reject_totals() == sums


@settings(max_examples=300, deadline=None)
@given(name=st.sampled_from(NAMES), body=st.binary(min_size=8, max_size=8))
def test_values_of_is_the_decode_loop_and_cantools(name: str, body: bytes) -> None:
    """The written-out decode of each layout against the loop over its decoders and
    against cantools' decode of the same payload."""
    spec = CODEC.db.spec(name)
    data = body[:spec.length]
    x = int.from_bytes(data, "little")
    loop: dict[str, float] | None = {}
    for sname, start, mask, sign, lo, hi, div, scale, offset in spec.decoders:
        r = (x >> start) & mask
        if sign and r & sign:
            r -= sign << 1
        if r < lo or r > hi:
            loop = None
            break
        assert loop is not None
        loop[sname] = r / div + offset if div else r * scale + offset
    got = spec.values_of(x)
    assert got == loop and (got is None or list(got) == list(loop or {}))
    if got is not None:
        ref = CANTOOLS.decode_message(spec.frame_id, data, decode_choices=False)
        for sname, v in got.items():
            assert v == pytest.approx(ref[sname], rel=1e-12, abs=1e-12)


@settings(max_examples=200, deadline=None)
@given(name=st.sampled_from(NAMES), body=st.binary(min_size=8, max_size=8))
def test_crc_of_is_the_crc_of_the_dbc_comment(name: str, body: bytes) -> None:
    spec = CODEC.db.spec(name)
    if not spec.protected:
        assert spec.crc_of is None
        return
    data = body[:spec.length]
    data_id = CODEC.data_id(name)
    assert spec.crc_of(data) == crc8_j1850(bytes([data_id & 0xFF, data_id >> 8]) + data[:-1])


@settings(max_examples=200, deadline=None)
@given(register=st.integers(0, 255), data=st.binary(max_size=16))
def test_crc8_of_prefix_is_crc8_continue(register: int, data: bytes) -> None:
    for n in range(len(data) + 1):
        assert crc8_of_prefix(register, n)(data) == crc8_continue(register, data, n)


def _clip_counts(codec: Codec) -> tuple:
    s = codec.sender
    return s.clipped_total, dict(s.clipped_frames), {n: dict(v) for n, v in s.clipped.items()}


@settings(max_examples=150, deadline=None)
@given(seq=st.lists(message_values(), min_size=1, max_size=4), counter=st.integers(0, 15),
       nan=st.booleans())
def test_encode_args_is_encode_and_cantools(seq: list[tuple[str, dict[str, float]]],
                                            counter: int, nan: bool) -> None:
    """Values given positionally (the written-out layout when every value is in range, the
    dict path otherwise): the same frames, counters and clip counts as encode with the dict,
    and cantools' payload; NaN raises the same error."""
    by_dict, by_args = Codec(), Codec()
    for codec in (by_dict, by_args):
        codec.reset_tx(start=counter)
    for k, (name, values) in enumerate(seq):
        if nan and k == len(seq) - 1:
            values = {**values, next(iter(values)): math.nan}
        args = tuple(values[s] for s in CODEC.db.spec(name).signal_map)
        try:
            want = by_dict.encode(name, values, clip=True)
        except EncodeRangeError:
            with pytest.raises(EncodeRangeError):
                by_args.sender.encode_args(name, args, clip=True)
            continue
        got = by_args.sender.encode_args(name, args, clip=True)
        assert (bytes(got.data), got.arbitration_id, got.dlc, got.is_extended_id) == (
            bytes(want.data), want.arbitration_id, want.dlc, want.is_extended_id)
        assert not got.is_rx
        step = sum(1 for n, _ in seq[:k] if n == name)  # this message's encodes before
        assert bytes(got.data) == cantools_payload(name, values, (counter + step) % 16)
        assert _clip_counts(by_args) == _clip_counts(by_dict)


def test_payload_of_is_the_encode_loop_over_the_whole_raw_range_of_valve_cmd() -> None:
    """VALVE_CMD's written-out layout against the sender's loop on every raw value of each
    current (the other one and enable varied), one step beyond each end (-1: out of range)
    and cantools on a stride of the grid and at both ends."""
    spec = CODEC.db.spec("VALVE_CMD")
    assert tuple(spec.signal_map) == ("i_a", "i_b", "enable")
    loop = Codec().sender
    for moved, k in (("i_a", 0), ("i_b", 1)):
        s = spec.signal_map[moved]
        for r in range(s.raw_min - 1, s.raw_max + 2):
            v = s.to_phys(r)
            args = [123.4, 567.8, r % 2]
            args[k] = v
            x = spec.payload_of(*args)
            if not s.raw_min <= r <= s.raw_max:
                assert x == -1, (moved, r)
                continue
            values = dict(zip(spec.signal_map, args, strict=True))
            assert x == loop._payload(spec, values, False)[0], (moved, r)
            if r % 97 == 0 or r in (s.raw_min, s.raw_max):
                tx = Codec()
                tx.reset_tx("VALVE_CMD", 5)
                msg = tx.sender.encode_args("VALVE_CMD", tuple(args))
                assert bytes(msg.data) == cantools_payload("VALVE_CMD", values, 5)
    for bad in (math.nan, math.inf, -math.inf):
        with pytest.raises((ValueError, OverflowError)):
            spec.payload_of(bad, 0.0, 1)


def test_valve_args_are_valve_values_in_the_dbcs_order() -> None:
    from types import SimpleNamespace

    from hil.can import frames

    spec = CODEC.db.spec("VALVE_CMD")
    assert tuple(spec.signal_map) == frames.VALVE_SIGNALS
    for cmd in (None, SimpleNamespace(i_a_mA=412.5, i_b_mA=0.0)):  # (what the two read)
        assert frames.valve_args(cmd) == tuple(frames.valve_values(cmd).values())
        assert dict(zip(frames.VALVE_SIGNALS, frames.valve_args(cmd), strict=True)) \
            == frames.valve_values(cmd)

"""Fuzzing the frame decoder: 10^5 random and mutated frames per message. The receiver never
raises, every rejected frame is counted with a reason, and every accepted one decodes to
values inside the DBC's ranges. (Seeded: the same frames every run; a failure is
reproducible.)"""

from __future__ import annotations

import zlib

import numpy as np
import pytest

from hil.can.codec import ERROR_FRAME, REASONS, Codec, RejectReason
from hil.can.dbc import load_dbc

N = 100_000
DB = load_dbc()


def _frames(name: str, rng: np.random.Generator) -> list:
    """N frames for ``name``: a third random payloads, a third single/multi-bit mutations of
    valid frames (CRC re-sealed for some, so range and counter checks are reached too), a
    third wrong lengths, foreign ids, remote and error frames. (Every random number is drawn
    at once per kind: numpy's draws one at a time cost more than the decoding under test.)"""
    import can

    from hil.can.e2e import crc8_continue

    spec = DB.specs[name]
    length = spec.length
    tx = Codec(DB)
    valid = []
    for _ in range(64):
        vals = {s.name: float(rng.uniform(s.minimum, s.maximum)) for s in spec.signals}
        valid.append(bytes(tx.encode(name, vals, clip=True).data))
    kinds = np.arange(N) % 6
    payload = rng.integers(0, 256, (N, 8), dtype=np.uint8)  # random bytes of kinds 0, 4, 5
    n_flips = rng.integers(1, 4, N)  # kinds 1, 2: 1-3 bit flips of a valid frame
    flip_bits = rng.integers(0, 8 * length, (N, 3))
    replayed = rng.integers(0, 64, N)  # kind 3: a valid frame in random order
    wrong_length = rng.integers(0, 9, N)  # kind 4
    odd = rng.integers(0, 3, N)  # kind 5: a foreign id, a remote or an error frame
    foreign_id = rng.integers(0, 1 << 29, N)
    foreign_ext = rng.integers(0, 2, N).astype(bool)
    out = []
    for i in range(N):
        kind = kinds[i]
        if kind == 0:  # random payload of the right length
            data = payload[i, :length].tobytes()
        elif kind in (1, 2):  # a valid frame with bits flipped
            data = bytearray(valid[i % 64])
            for bit in flip_bits[i, :n_flips[i]]:
                data[bit // 8] ^= 1 << (bit % 8)
            if kind == 2 and spec.protected:  # re-sealed: the CRC passes, the rest is tested
                data[-1] = crc8_continue(spec.crc_register, data, len(data) - 1)
            data = bytes(data)
        elif kind == 3:  # a valid frame, replayed in random order (counter checks)
            data = valid[replayed[i]]
        elif kind == 4:  # wrong length
            data = payload[i, :wrong_length[i]].tobytes()
        else:  # foreign / odd frames
            o = odd[i]
            out.append(can.Message(arbitration_id=int(foreign_id[i]) if o == 0 else spec.frame_id,
                                   is_extended_id=bool(foreign_ext[i]) if o == 0 else True,
                                   is_remote_frame=o == 1, is_error_frame=o == 2,
                                   data=b"" if o else payload[i].tobytes(),
                                   dlc=0 if o else 8, check=False))
            continue
        out.append(can.Message(arbitration_id=spec.frame_id, is_extended_id=spec.is_extended,
                               data=data, dlc=len(data), check=False))
    return out


@pytest.mark.parametrize("name", DB.message_names)
def test_decoder_never_raises_and_accounts_for_every_frame(name: str) -> None:
    rng = np.random.default_rng(zlib.crc32(name.encode()))  # str hash() is salted per run
    rx = Codec(DB)
    frames = _frames(name, rng)
    accepted = error_frames = 0
    for k, msg in enumerate(frames):
        frame, _name, reason = rx.decode_with_reason(msg, k * 0.005)
        if msg.is_error_frame:  # a bus error report: handed on as such, never a reject
            assert frame is None and reason == ERROR_FRAME, reason
            error_frames += 1
        elif frame is None:
            assert reason in REASONS and reason != RejectReason.DECODE_ERROR.value, reason
        else:
            accepted += 1
            spec = DB.specs[frame.name]
            for s in spec.signals:
                assert s.minimum - 1e-9 <= frame.values[s.name] <= s.maximum + 1e-9
    total_rejects = sum(sum(per.values()) for per in rx.rejects.values())
    assert error_frames > 0
    assert accepted + total_rejects + error_frames == len(frames) == N
    assert rx.rejects["<unknown>"]["decode_error"] == 0
    for reason in ("crc", "length", "counter_repeat"):
        assert rx.rejects[name][reason] > 0, (name, reason)  # the fuzz reached every check

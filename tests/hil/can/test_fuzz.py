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
    third wrong lengths, foreign ids, remote and error frames."""
    import can

    spec = DB.specs[name]
    tx = Codec(DB)
    valid = []
    for _ in range(64):
        vals = {s.name: float(rng.uniform(s.minimum, s.maximum)) for s in spec.signals}
        valid.append(bytes(tx.encode(name, vals, clip=True).data))
    out = []
    for i in range(N):
        kind = i % 6
        if kind == 0:  # random payload of the right length
            data = rng.integers(0, 256, spec.length, dtype=np.uint8).tobytes()
        elif kind in (1, 2):  # a valid frame with bits flipped
            data = bytearray(valid[i % 64])
            for _ in range(int(rng.integers(1, 4))):
                bit = int(rng.integers(0, 8 * spec.length))
                data[bit // 8] ^= 1 << (bit % 8)
            if kind == 2 and spec.protected:  # re-sealed: the CRC passes, the rest is tested
                from hil.can.e2e import crc8_continue

                data[-1] = crc8_continue(spec.crc_register, data, len(data) - 1)
            data = bytes(data)
        elif kind == 3:  # a valid frame, replayed in random order (counter checks)
            data = valid[int(rng.integers(0, 64))]
        elif kind == 4:  # wrong length
            n = int(rng.integers(0, 9))
            data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        else:  # foreign / odd frames
            odd = int(rng.integers(0, 3))
            fid = int(rng.integers(0, 1 << 29))
            out.append(can.Message(arbitration_id=fid if odd == 0 else spec.frame_id,
                                   is_extended_id=bool(rng.integers(0, 2)) if odd == 0 else True,
                                   is_remote_frame=odd == 1, is_error_frame=odd == 2,
                                   data=b"" if odd else rng.integers(0, 256, 8,
                                                                     dtype=np.uint8).tobytes(),
                                   dlc=0 if odd else 8, check=False))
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

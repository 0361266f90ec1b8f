"""J1939 source addresses in the codec: a sender stamps the address it claimed into the DBC's
identifiers, and a receiver takes a DBC message's PGN only from the source address trusted
for it; from any other it is rejected as ``source``, counted, never decoded."""

from __future__ import annotations

import can

from hil.can.codec import Codec
from hil.can.routes import pgn_of, source_of

SWING = {"omega": 0.25, "theta": 0.0}


def spoofed(msg: can.Message, source: int) -> can.Message:
    return can.Message(arbitration_id=(msg.arbitration_id & ~0xFF) | source,
                       is_extended_id=True, data=msg.data, dlc=msg.dlc)


def test_a_foreign_source_is_rejected_and_counted_and_leaves_the_sender_alone() -> None:
    tx, rx = Codec(), Codec()
    first = tx.encode("SWING_STATE", SWING)
    assert source_of(first.arbitration_id) == 0x11  # the DBC's plant address
    accepted = rx.decode(first, 0.0)
    assert accepted is not None
    fake = spoofed(tx.encode("SWING_STATE", {"omega": 1.5, "theta": 0.0}), 0x99)
    frame, name, reason = rx.decode_with_reason(fake, 0.005)
    assert frame is None and name == "SWING_STATE" and reason == "source"
    assert rx.rejects["SWING_STATE"]["source"] == 1 and rx.source_rejects == 1
    assert rx.reject_totals()["source"] == 1 and rx.reject_totals()["unknown_id"] == 0
    assert rx.rx_info("SWING_STATE").valid  # the genuine sender's state is untouched
    # the genuine sender's next frame (the counter the spoofed frame carried) is accepted:
    # the foreign frame never reached the counter check
    genuine = tx.encode("SWING_STATE", SWING, counter=(accepted.counter + 1) % 16)
    assert rx.decode(genuine, 0.010) is not None


def test_a_claimed_address_is_stamped_and_trusted() -> None:
    tx, rx = Codec(), Codec()
    tx.sender.set_source(["SWING_STATE", "MOTOR_PRESSURES"], 0x82)
    msg = tx.encode("SWING_STATE", SWING)
    assert source_of(msg.arbitration_id) == 0x82
    assert pgn_of(msg.arbitration_id) == pgn_of(tx.frame_id("SWING_STATE"))
    assert tx.sender.frame_id_sent("SWING_STATE") == msg.arbitration_id
    assert source_of(tx.sender.frame_id_sent("LINK_ANGLES")) == 0x11  # not re-addressed
    assert rx.decode_with_reason(msg, 0.0)[2] == "source"  # not trusted yet
    rx.trust_source(["SWING_STATE"], 0x82)
    assert rx.trusted_source("SWING_STATE") == 0x82
    assert rx.decode(tx.encode("SWING_STATE", SWING), 0.005) is not None
    # and the old address is foreign now
    old = spoofed(tx.encode("SWING_STATE", SWING), 0x11)
    assert rx.decode_with_reason(old, 0.010)[2] == "source"

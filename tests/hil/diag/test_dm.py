"""DM1/DM2/DM3/DM11 of the fault memory: the J1939-73 byte layout, checked against
python-can-j1939's independent DTC and lamp decoder; the DM1 schedule and the clears on a
small fake J1939 node (send_pgn/provide: the node's API, hil/j1939/node.py)."""

from __future__ import annotations

import pytest
from j1939.diagnostic_messages import DTC, DtcLamp

from hil.diag.dm import (
    ACKNOWLEDGE,
    PGN_DM1,
    PGN_DM2,
    PGN_DM3,
    PGN_DM11,
    DiagnosticMessages,
    DmDtc,
    acknowledgment,
    decode_dm,
    encode_dm,
)
from hil.diag.dtc import dtc_by_key
from hil.diag.memory import FaultMemory

S, C, L = "swing_state_stale", "crc_reject", "link_angles_stale"
FRAME = {"omega": 0.2}


class FakeNode:
    """send_pgn/provide as hil/j1939/node.py's J1939Node offers them, recorded."""

    def __init__(self, address: int | None = 0x21) -> None:
        self.address = address
        self.sent: list[tuple[int, bytes, int, int]] = []
        self.providers: dict = {}

    def send_pgn(self, pgn, data, destination=0xFF, priority=6):
        if self.address is None:
            return False
        self.sent.append((pgn, bytes(data), destination, priority))
        return True

    def provide(self, pgn, respond):
        self.providers[pgn] = respond

    def request(self, pgn, requester=0xF9):
        return self.providers[pgn](requester)

    def of(self, pgn):
        return [d for p, d, _dst, _pr in self.sent if p == pgn]


def independent(data: bytes) -> tuple[dict, list[dict]]:
    """Lamps and DTCs as python-can-j1939 reads a DM1 (its Dm1 parser, J1939-73)."""
    lamp = DtcLamp()
    lamps = {"pl": lamp.get_status(data[0] & 3, data[1] & 3),
             "awl": lamp.get_status(data[0] >> 2 & 3, data[1] >> 2 & 3),
             "rsl": lamp.get_status(data[0] >> 4 & 3, data[1] >> 4 & 3),
             "mil": lamp.get_status(data[0] >> 6 & 3, data[1] >> 6 & 3)}
    dtcs = []
    for k in range((len(data) - 2) // 4):
        d = DTC(dtc=int.from_bytes(data[2 + 4 * k:6 + 4 * k], "little"))
        dtcs.append({"spn": d.spn, "fmi": d.fmi, "oc": d.oc, "cm": d.cm})
    return lamps, dtcs


def mem(**kw) -> FaultMemory:
    kw.setdefault("heal_s", 2.0)
    m = FaultMemory(None, **kw)
    m.new_operation_cycle()
    return m


def test_no_dtc_is_the_all_zero_dtc_in_eight_bytes():
    data = encode_dm([])
    assert data == bytes([0, 0xFF, 0, 0, 0, 0, 0xFF, 0xFF])
    lamps, dtcs = independent(data)
    assert set(lamps.values()) == {DtcLamp.OFF} and dtcs[0] == {"spn": 0, "fmi": 0, "oc": 0,
                                                                "cm": 0}
    assert decode_dm(data).dtcs == () and decode_dm(data).lamps == frozenset()


def test_every_table_dtc_round_trips_through_the_independent_decoder():
    for d in dtc_by_key().values():
        m = mem()
        m.update(frozenset({d.key}), 1.0, FRAME)
        data = encode_dm(m.active())
        assert len(data) == 8
        lamps, dtcs = independent(data)
        assert dtcs == [{"spn": d.spn, "fmi": d.fmi, "oc": 1, "cm": 0}], d
        want = {"red": "rsl", "amber": "awl", "protect": "pl"}[d.lamp]
        assert {k for k, v in lamps.items() if v == DtcLamp.ON} == {want}
        assert decode_dm(data).dtcs == (
            DmDtc(d.spn, d.fmi, 1),)


def test_two_dtcs_with_their_counts_and_both_lamps():
    m = mem(heal_s=0.0)
    for t in (1.0, 3.0):
        m.update(frozenset({C}), t, FRAME)
        m.update(frozenset(), t + 1, {})
    m.update(frozenset({C, S}), 10.0, FRAME)
    data = encode_dm(m.active())
    assert len(data) == 2 + 2 * 4  # more than 8 bytes: the node sends it by BAM
    lamps, dtcs = independent(data)
    c, s = dtc_by_key()[C], dtc_by_key()[S]
    # (two at once: in the table's order)
    assert dtcs == [{"spn": s.spn, "fmi": s.fmi, "oc": 1, "cm": 0},
                    {"spn": c.spn, "fmi": c.fmi, "oc": 3, "cm": 0}]
    assert lamps["rsl"] == lamps["awl"] == DtcLamp.ON and lamps["mil"] == DtcLamp.OFF


def test_dm1_every_period_and_at_once_on_a_change():
    node, m = FakeNode(), mem()
    dm = DiagnosticMessages(node, m, period_s=1.0)
    assert dm.poll(0.0)  # the first at once
    assert not dm.poll(0.5)
    assert dm.poll(1.0)  # its period
    m.update(frozenset({S}), 1.2, FRAME)
    assert dm.poll(1.2)  # a change: at once
    assert not dm.poll(1.3)
    sent = node.of(PGN_DM1)
    assert len(sent) == 3 and decode_dm(sent[-1]).dtcs[0].spn == dtc_by_key()[S].spn
    assert all(dst == 0xFF and pr == 6 for p, _d, dst, pr in node.sent)


def test_dm1_refused_without_an_address_goes_out_once_claimed():
    node, m = FakeNode(address=None), mem()
    dm = DiagnosticMessages(node, m)
    assert not dm.poll(0.0) and dm.dm1_refused == 1 and dm.dm1_sent == 0
    assert not dm.poll(0.1) and dm.dm1_refused == 2
    node.address = 0x21
    assert dm.poll(0.2) and dm.dm1_sent == 1  # at once when the node has its address
    assert not dm.poll(0.3)


def test_dm2_on_request_lists_previously_active_with_counts():
    node, m = FakeNode(), mem(heal_s=0.0)
    for t in (1.0, 3.0):
        m.update(frozenset({L}), t, FRAME)
        m.update(frozenset(), t + 1, {})
    m.update(frozenset({S}), 5.0, FRAME)
    DiagnosticMessages(node, m)
    dm2 = decode_dm(node.request(PGN_DM2))
    assert dm2.dtcs == (DmDtc(dtc_by_key()[L].spn, dtc_by_key()[L].fmi, 2),)
    assert dm2.lamps == {"red"}  # the lamps lit now
    assert decode_dm(node.request(PGN_DM1)).dtcs[0].spn == dtc_by_key()[S].spn


def test_dm3_clears_previously_active_and_acknowledges():
    node, m = FakeNode(), mem(heal_s=0.0)
    m.update(frozenset({L}), 1.0, FRAME)
    m.update(frozenset({S}), 2.0, FRAME)
    dm = DiagnosticMessages(node, m)
    assert node.request(PGN_DM3, requester=0xF9) == ACKNOWLEDGE  # the node acknowledges
    assert m.previously_active() == [] and [r.defn.key for r in m.active()] == [S]
    assert dm.clears[PGN_DM3] == 1


def test_acknowledgment_layout():
    ack = acknowledgment(PGN_DM3, 0xF9)
    assert ack == bytes([0, 0xFF, 0xFF, 0xFF, 0xF9, 0xCC, 0xFE, 0x00])
    assert int.from_bytes(ack[5:], "little") == 65228


def test_dm11_clears_active_ones_no_longer_present_and_sends_dm1():
    node, m = FakeNode(), mem(heal_s=5.0)
    m.update(frozenset({S, C}), 1.0, FRAME)
    m.update(frozenset({S}), 2.0, FRAME)  # C healing
    dm = DiagnosticMessages(node, m)
    dm.poll(2.0)
    assert node.request(PGN_DM11) == ACKNOWLEDGE
    assert [r.defn.key for r in m.active()] == [S] and m.record(C) is None
    assert dm.poll(2.1)  # the new DM1 at the next poll
    assert len(decode_dm(node.of(PGN_DM1)[-1]).dtcs) == 1


@pytest.mark.parametrize("data", [b"", b"\x00\xff\x00"])
def test_a_short_dm_is_refused(data):
    with pytest.raises(ValueError):
        decode_dm(data)

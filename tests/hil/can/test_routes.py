"""J1939 identifier fields and the hand-off of protocol frames (hil/can/routes.py): a routed
frame reaches its handler and never the application decoder; the routes' receive filters let
exactly the routed frames through a filtering bus (swinghil) opened for the inputs only."""

from __future__ import annotations

import itertools
import time

import can
import pytest

from controller.params import load_controller_params
from hil.app import ServiceSetup, build_service, input_bus
from hil.can.routes import GLOBAL_ADDRESS, Routes, destination_of, j1939_id, pgn_of, source_of

PGN_REQUEST = 0xEA00  #: PDU1
PGN_DM1 = 0xFECA  #: PDU2
CONTROLLER_SA, TESTER_SA = 0x21, 0xF1
RECV_TIMEOUT_S = 2.0  #: a frame that passes the filters arrives far sooner
_channels = itertools.count()


def test_identifier_fields_round_trip() -> None:
    fid = j1939_id(PGN_REQUEST, TESTER_SA, CONTROLLER_SA, priority=6)
    assert fid == 0x18EA21F1
    assert (pgn_of(fid), source_of(fid), destination_of(fid)) == (PGN_REQUEST, TESTER_SA,
                                                                  CONTROLLER_SA)
    b = j1939_id(PGN_DM1, CONTROLLER_SA, priority=6)
    assert b == 0x18FECA21 and destination_of(b) == GLOBAL_ADDRESS and pgn_of(b) == PGN_DM1
    with pytest.raises(ValueError, match="out of range"):
        j1939_id(PGN_DM1, 256)


def _msg(fid: int, **kw: object) -> can.Message:
    return can.Message(arbitration_id=fid, is_extended_id=True, data=b"\0" * 8, **kw)


def test_dispatch_by_pgn_and_destination() -> None:
    got: list[int] = []
    r = Routes()
    r.add(PGN_REQUEST, lambda m: got.append(m.arbitration_id),
          destinations=(CONTROLLER_SA, GLOBAL_ADDRESS))
    assert r.dispatch(_msg(j1939_id(PGN_REQUEST, TESTER_SA, CONTROLLER_SA)))
    assert r.dispatch(_msg(j1939_id(PGN_REQUEST, TESTER_SA, GLOBAL_ADDRESS)))
    assert not r.dispatch(_msg(j1939_id(PGN_REQUEST, TESTER_SA, 0x11)))  # another node's
    assert not r.dispatch(_msg(j1939_id(PGN_DM1, TESTER_SA)))  # no route
    assert not r.dispatch(can.Message(arbitration_id=0x7E0, is_extended_id=False))
    assert not r.dispatch(_msg(j1939_id(PGN_REQUEST, TESTER_SA, CONTROLLER_SA),
                               is_error_frame=True))
    assert len(got) == 2 and r.handed == 2
    with pytest.raises(ValueError, match="already has a handler"):
        r.add(PGN_REQUEST, got.append)


def test_a_handler_that_raises_is_counted_not_raised() -> None:
    r = Routes()

    def bad(_m: can.Message) -> None:
        raise RuntimeError("protocol bug")

    r.add(PGN_DM1, bad)
    assert r.dispatch(_msg(j1939_id(PGN_DM1, TESTER_SA)))
    assert r.handler_errors == 1


class Recorder:
    def __init__(self, service) -> None:
        self.frames: list[can.Message] = []
        service.routes.add(PGN_REQUEST, self.frames.append,
                           destinations=(CONTROLLER_SA, GLOBAL_ADDRESS))
        self.started = self.closed = False

    def start(self) -> None:
        self.started = True

    def close(self) -> None:
        self.closed = True


def test_a_sidecars_frames_pass_the_input_filters_and_skip_the_decoder() -> None:
    """On swinghil (filters applied in the interface) the service's bus is opened for the
    input ids only; the sidecar's route widens them, and a routed frame reaches the sidecar
    through the tick's drain, not the decoder's unknown-id count."""
    channel = f"test-routes-{next(_channels)}"
    made: list[Recorder] = []

    def factory(service) -> Recorder:
        made.append(Recorder(service))
        return made[-1]

    setup = ServiceSetup(load_controller_params(), lockstep=True, sidecars=(factory,))
    running = build_service(setup, input_bus("swinghil", channel))
    peer = can.Bus(interface="swinghil", channel=channel)
    try:
        running.start()
        assert made and made[0].started
        peer.send(_msg(j1939_id(PGN_REQUEST, TESTER_SA, CONTROLLER_SA)))
        peer.send(_msg(j1939_id(PGN_REQUEST, TESTER_SA, 0x11)))  # filtered out
        svc = running.service
        deadline = time.monotonic() + RECV_TIMEOUT_S
        while not made[0].frames and time.monotonic() < deadline:
            svc.inputs.drain(svc.bus, running.clock.now())
            time.sleep(0.01)
        assert [m.arbitration_id for m in made[0].frames] == [0x18EA21F1]
        assert svc.codec.unknown_ids == {}
    finally:
        running.close()
        peer.shutdown()
    assert made[0].closed


def test_the_filters_pass_exactly_the_routed_frames() -> None:
    r = Routes()
    r.add(PGN_REQUEST, lambda _m: None, destinations=(CONTROLLER_SA,))
    r.add(0xDA00, lambda _m: None)  # PDU1, any destination
    r.add(PGN_DM1, lambda _m: None)  # PDU2
    bus = can.Bus(interface="virtual", channel=f"test-routes-f-{next(_channels)}",
                  can_filters=r.filters())
    try:
        passes = [bus._matches_filters(_msg(fid)) for fid in (
            j1939_id(PGN_REQUEST, TESTER_SA, CONTROLLER_SA),
            j1939_id(PGN_REQUEST, TESTER_SA, 0x11),
            j1939_id(0xDA00, TESTER_SA, 0x42),
            j1939_id(PGN_DM1, 0x00),
            j1939_id(0xFECB, 0x00))]
    finally:
        bus.shutdown()
    assert passes == [True, False, True, True, False]

"""Both sides as J1939 nodes, closed loop in lockstep on a ``swinghil`` bus (whose receive
filters are real, as SocketCAN's): the plant emulator and the controller each claim their
address before sending a frame; a third node with a lower NAME takes the plant's address
mid-run, the plant moves to another one, stamps it into its sensor frames, and the
controller follows it there (by the plant's NAME) and keeps ticking on its sensor sets."""

from __future__ import annotations

import dataclasses
import threading
import time
import uuid

import can

from controller.params import load_controller_params
from hil.app import ServiceSetup, build_service, input_bus
from hil.app.j1939 import j1939_sidecar, node_of
from hil.can.bus import id_filters, open_bus
from hil.can.codec import Codec
from hil.can.routes import j1939_id, source_of
from hil.emulator.j1939 import PLANT_NAME, PlantNode
from hil.emulator.node import Emulator
from hil.j1939.name import J1939Name
from hil.j1939.node import PGN_ADDRESS_CLAIMED
from hil.service.config import ServiceConfig
from hil.service.service import State
from plant_emulator.scenario import load_scenario

#: the frames the plant sends in one period (OPERATOR_CMD only every fourth)
PERIOD_FRAMES = ("OPERATOR_CMD", "SWING_STATE", "MOTOR_PRESSURES", "LINK_ANGLES")


def wait_for(cond, timeout_s: float = 20.0) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and not cond():
        time.sleep(0.01)
    return cond()


def test_both_sides_claim_and_the_controller_follows_the_plant() -> None:
    channel = f"j1939-loop-{uuid.uuid4().hex[:8]}"
    cfg = dataclasses.replace(ServiceConfig(hold_time_s=0.05), j1939_enabled=True)
    running = build_service(
        ServiceSetup(params=load_controller_params(), config=cfg, lockstep=True,
                     sidecars=(j1939_sidecar(cfg, "excavator-9", "arc-n"),)),
        input_bus("swinghil", channel))
    codec_p = Codec()
    bus_p = open_bus("swinghil", channel, can_filters=id_filters([codec_p.frame_id("VALVE_CMD")]))
    scenario = dataclasses.replace(load_scenario("const-flat"), duration_s=30.0)
    emu = Emulator(bus_p, codec_p, scenario)
    plant = PlantNode(emu, bus_p)
    other = can.Bus(interface="swinghil", channel=channel)
    watch: can.BusABC | None = None
    svc = running.service
    threads = [threading.Thread(target=lambda: running.run(idle_timeout_s=20.0), daemon=True),
               threading.Thread(target=emu.run_lockstep, daemon=True)]
    try:
        running.start()
        plant.start()
        for th in threads:
            th.start()
        assert wait_for(lambda: svc.state is State.ACTIVE)
        assert plant.node.address == 0x11 and node_of(svc).address == 0x21
        assert emu.held > 0  # the plant held its first sensor set until its claim stood
        assert wait_for(lambda: running.sidecars[0].plant_name == PLANT_NAME.to_int())
        # a node with a lower NAME claims 0x11: the plant moves, the controller follows
        other.send(can.Message(arbitration_id=j1939_id(PGN_ADDRESS_CLAIMED, 0x11),
                               is_extended_id=True,
                               data=J1939Name(identity_number=1).to_bytes()))
        assert wait_for(lambda: plant.node.address == 0x80)
        assert wait_for(lambda: svc.codec.trusted_source("SWING_STATE") == 0x80)
        # a frame the plant had built from 0x11 before it lost the address may still arrive
        # after the controller followed (its check and its send are two steps, as a frame
        # queued in a real CAN controller): rejected as foreign, at most one period's frames
        moved_rejects = svc.codec.source_rejects
        assert moved_rejects <= len(PERIOD_FRAMES)
        sets = svc.inputs.sets
        assert wait_for(lambda: svc.inputs.sets > sets + 50)  # ticking on the new address
        # a member that joins now sees only what is sent from now on (swinghil keeps the
        # frames a full member could not take for it, in order, so an early member that read
        # nothing until here would get the plant's frames from before the move first)
        watch = can.Bus(interface="swinghil", channel=channel)
        seen: list[int] = []
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            m = watch.recv(0.05)
            if m is not None and m.arbitration_id & ~0xFF == codec_p.frame_id(
                    "SWING_STATE") & ~0xFF:
                seen.append(source_of(m.arbitration_id))
        assert seen and set(seen) == {0x80}
        # nothing foreign once it moved: the plant was followed
        assert svc.codec.source_rejects == moved_rejects
    finally:
        svc.stop_event.set()
        emu.stop_event.set()
        for th in threads:
            th.join(timeout=10)
        plant.close()
        running.close()
        emu.close()
        for b in (bus_p, other, watch):
            if b is not None:
                b.shutdown()

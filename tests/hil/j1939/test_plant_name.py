"""The plant emulator's J1939 NAME and addresses come from a settings file (the ``[j1939]``
table of hil/configs/plant_j1939.toml, or ``hil emulator --plant-config FILE``), not from the
code: the shipped file gives the documented NAME, another file gives another NAME that an
independent J1939 stack (python-can-j1939) sees the plant claim with, and a wrong file is one
clear line naming the file and the key."""

from __future__ import annotations

import uuid
from pathlib import Path

import j1939
import pytest

from hil.can.bus import id_filters, open_bus
from hil.can.codec import Codec
from hil.cli import main
from hil.emulator.j1939 import (
    DEFAULT_PLANT_CONFIG,
    PLANT_NAME,
    PlantConfigError,
    PlantNode,
    load_plant_node_config,
)
from hil.emulator.node import Emulator
from hil.j1939.name import J1939Name
from hil.j1939.node import PGN_ADDRESS_CLAIMED
from plant_emulator.scenario import load_scenario
from tests.hil.j1939.test_node import Peer, wait_for

OTHER = """[j1939]
preferred_address = 0x12
address_min = 0x90
address_max = 0x9F
arbitrary_address_capable = false
identity_number = 0x1ABCD
manufacturer_code = 0x155
function = 200
function_instance = 3
ecu_instance = 2
vehicle_system = 40
vehicle_system_instance = 5
industry_group = 3
"""


def test_the_shipped_file_is_the_documented_plant_name() -> None:
    cfg = load_plant_node_config()
    assert cfg.name == PLANT_NAME == J1939Name(identity_number=0x11, function=128,
                                               industry_group=3,
                                               arbitrary_address_capable=True)
    assert cfg.preferred_address == 0x11 and cfg.address_range == (0x80, 0xF7)
    assert load_plant_node_config(DEFAULT_PLANT_CONFIG) == cfg


def test_another_file_gives_the_plant_another_name_on_the_bus(tmp_path: Path) -> None:
    path = tmp_path / "plant.toml"
    path.write_text(OTHER)
    cfg = load_plant_node_config(path)
    want = J1939Name(identity_number=0x1ABCD, manufacturer_code=0x155, ecu_instance=2,
                     function_instance=3, function=200, vehicle_system=40,
                     vehicle_system_instance=5, industry_group=3)
    assert cfg.name == want and cfg.preferred_address == 0x12
    assert cfg.address_range == (0x90, 0x9F) and not cfg.accepts_commanded_address
    channel = f"plant-name-{uuid.uuid4().hex[:8]}"
    peer = Peer(channel)
    codec = Codec()
    bus = open_bus("swinghil", channel, can_filters=id_filters([codec.frame_id("VALVE_CMD")]))
    emu = Emulator(bus, codec, load_scenario("const-flat"))
    plant = PlantNode(emu, bus, config=cfg)
    try:
        peer.add_ca(j1939.Name(identity_number=7), 0x30)
        plant.start()
        assert wait_for(lambda: peer.received(PGN_ADDRESS_CLAIMED, 0x12))
        theirs = j1939.Name(bytes=peer.received(PGN_ADDRESS_CLAIMED, 0x12)[0])
        assert theirs.value == want.to_int()  # decoded by the other stack
        assert (theirs.identity_number, theirs.manufacturer_code, theirs.function,
                theirs.vehicle_system, theirs.arbitrary_address_capable) == (
                    0x1ABCD, 0x155, 200, 40, 0)
        assert wait_for(lambda: plant.node.address == 0x12)
    finally:
        plant.close()
        peer.close()
        bus.shutdown()


@pytest.mark.parametrize(("edit", "words"), [
    (("function = 200", "function = 256"), "j1939.function must be an integer >= 0 and <= 255"),
    (("function = 200", "fnction = 200"), "unknown key j1939.fnction"),
    (("ecu_instance = 2\n", ""), "j1939.ecu_instance is missing"),
    (("address_min = 0x90", "address_min = 0xA0"), "address_min 160 is above address_max"),
    (("[j1939]", "[j1393]"), "expected one table [j1939]"),
])
def test_a_wrong_file_is_one_line_naming_the_key(tmp_path: Path, edit: tuple[str, str],
                                                 words: str) -> None:
    path = tmp_path / "plant.toml"
    path.write_text(OTHER.replace(*edit))
    with pytest.raises(PlantConfigError) as info:
        load_plant_node_config(path)
    assert str(path) in str(info.value) and words in str(info.value)
    assert "\n" not in str(info.value)


def test_hil_emulator_refuses_a_wrong_plant_config_before_opening_the_bus(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "plant.toml"
    path.write_text(OTHER.replace("industry_group = 3", "industry_group = 9"))
    channel = f"plant-cli-{uuid.uuid4().hex[:8]}"
    argv = ["emulator", "--interface", "swinghil", "--channel", channel, "--lockstep",
            "--j1939", "--plant-config", str(path), "--out", str(tmp_path / "truth.csv")]
    assert main(argv) == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert "j1939.industry_group" in last and str(path) in last
    assert not (tmp_path / "truth.csv").exists()

"""The generated A2L (hil/xcp/a2l.py) loads in pya2ldb (an A2L database no one here wrote)
without errors, and its objects are the slave's address map: names, addresses, types,
limits, read-only flags, measurement addresses, and the CAN ids in its XCP IF_DATA."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

import pytest

# pya2ldb (its SQLAlchemy model: seconds of CPU) is imported by the fixture, on the one worker
# that runs this module, not by every worker that collects it
if importlib.util.find_spec("pya2l") is None:
    pytest.skip("could not import 'pya2l': pya2ldb is not installed", allow_module_level=True)

from controller.params import load_controller_params
from controller.retune import ARC_LIVE_FIELDS
from hil.xcp.config import XcpConfig
from hil.xcp.memory import cal_objects, meas_objects
from hil.xcp.sidecar import write_a2l

CFG = XcpConfig(master_id=0x18EF21F1, slave_id=0x18EFF121)


@pytest.fixture(scope="module")
def a2l(tmp_path_factory: pytest.TempPathFactory):
    import pya2l

    path = tmp_path_factory.mktemp("a2l") / "swing-hil.a2l"
    write_a2l(path, load_controller_params(), ARC_LIVE_FIELDS, CFG, "arc")
    session = pya2l.import_a2l(str(path), in_memory=True, progress_bar=False,
                               encoding="latin-1", loglevel="ERROR")
    return path, session


def test_it_loads_without_errors(a2l) -> None:
    from pya2l.api.validate import Level, Validator

    _path, session = a2l
    messages = list(Validator(session, loglevel="ERROR")())
    assert not [m for m in messages if m.type >= Level.ERROR]
    # the only warnings: three file keys longer than C90's 31 characters
    assert all("exceeds 32 chars" in m.text for m in messages), messages


def test_characteristics_are_the_calibration_map(a2l) -> None:
    from pya2l import model

    _path, session = a2l
    rows = {c.name: c for c in session.query(model.Characteristic).all()}
    objs = cal_objects(ARC_LIVE_FIELDS)
    assert set(rows) == {o.name for o in objs}
    for o in objs:
        c = rows[o.name]
        assert c.address == o.address, o.name
        assert (c.lowerLimit, c.upperLimit) == (o.lower, o.upper), o.name
        assert c.type == ("VAL_BLK" if o.count > 1 else "VALUE")
        assert bool(c.read_only) == (not o.writable), o.name
        assert c.deposit == f"RL_{o.datatype}"


def test_measurements_are_the_measurement_map(a2l) -> None:
    from pya2l import model

    _path, session = a2l
    rows = {m.name: m for m in session.query(model.Measurement).all()}
    assert set(rows) == {m.name for m in meas_objects()}
    for m in meas_objects():
        r = rows[m.name]
        assert r.ecu_address.address == m.address and r.datatype == m.datatype, m.name


def test_the_xcp_if_data_states_the_can_ids_and_the_event(a2l) -> None:
    path, _session = a2l
    text = path.read_text(encoding="latin-1")
    assert re.search(r"CAN_ID_MASTER 0x98EF21F1\b", text)  # bit 31: a 29-bit id
    assert re.search(r"CAN_ID_SLAVE 0x98EFF121\b", text)
    assert '/begin EVENT "tick" "tick" 0 DAQ 255 5 6 0 /end EVENT' in text
    assert Path(path).name == "swing-hil.a2l"

"""docs/telemetry.schema.json validates what hil.telemetry.record makes (and rejects bad data)."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path
from typing import Any

import jsonschema
import pytest
from hypothesis import given
from hypothesis import strategies as st

from controller.types import Command, Diagnostics, Measurement
from hil.telemetry.publisher import to_json
from hil.telemetry.record import (
    RECORD_FIELDS,
    REJECT_REASONS,
    SCHEMA_VERSION,
    make_event,
    make_record,
)

SCHEMA = json.loads(
    (Path(__file__).resolve().parents[3] / "docs" / "telemetry.schema.json").read_text())


def validator(part: str) -> jsonschema.protocols.Validator:
    sub = {"$schema": SCHEMA["$schema"], "$defs": SCHEMA["$defs"], "$ref": f"#/$defs/{part}"}
    cls = jsonschema.validators.validator_for(SCHEMA)
    cls.check_schema(SCHEMA)
    return cls(sub)


RECORD = validator("record")
EVENT = validator("event")
STATUS = validator("status")

floats = st.floats(allow_nan=True, allow_infinity=True, width=64)


def _m(omega: float, p1: float) -> Measurement:
    return Measurement(t=1.0, omega=omega, p1=p1, p2=20.0, Ps=255.0, q=(0.1, 0.2, 0.3),
                       omega_input=0.5)


def _cmd(x: float) -> Command:
    d = Diagnostics(omega_d=x, omega_d_dot=0.1, omega_d_ddot=0.0, e_w=x, P_L=100.0, P_Ld=x,
                    P_Lds=0.0, e_p=1.0, Q_Ld=x, Q_Lda=0.0, Q_Lds=0.0, robust_gain=x, u=0.2,
                    beta_hat=(x, 2.0, 3.0, 4.0, 5.0, 6.0))
    return Command(i_a_mA=x, i_b_mA=0.0, diag=d)


def _roundtrip(rec: dict[str, Any]) -> dict[str, Any]:
    return json.loads(to_json(rec))  # what a subscriber sees


def test_schema_version_matches_code() -> None:
    assert SCHEMA["$defs"]["record"]["properties"]["schema"]["const"] == SCHEMA_VERSION
    assert set(SCHEMA["$defs"]["record"]["properties"]["rejects"]["required"]) == set(
        REJECT_REASONS)
    # every field make_record writes is described in the schema
    assert set(RECORD_FIELDS) <= set(SCHEMA["$defs"]["record"]["properties"])


@given(omega=floats, p1=floats, x=floats, with_m=st.booleans(), with_cmd=st.booleans(),
       seq=st.integers(0, 2**40), lateness=floats)
def test_every_record_validates(omega: float, p1: float, x: float, with_m: bool,
                                with_cmd: bool, seq: int, lateness: float) -> None:
    rec = make_record(seq, 12.5, 1.7e9, "ACTIVE", _m(omega, p1) if with_m else None,
                      _cmd(x) if with_cmd else None, lateness, 1e-4,
                      {"crc": 2, "decode_error": 1}, 3)
    RECORD.validate(_roundtrip(rec))
    assert set(RECORD_FIELDS) == set(rec)
    if with_m and not math.isfinite(omega):
        assert rec["omega"] is None
    if with_cmd and math.isfinite(x):
        assert rec["Q_Ld"] == x and rec["beta_hat"][0] == x


def test_record_values_and_nulls() -> None:
    rec = make_record(7, 1.0, 2.0, "SAFE", _m(0.25, 150.0), None, 0.0, 0.0, {}, 0)
    assert rec["omega"] == 0.25 and rec["P_L"] == pytest.approx(130.0)  # p1 - p2
    assert rec["omega_d"] is None and rec["beta_hat"] is None and rec["i_a_mA"] is None
    assert rec["rejects"] == dict.fromkeys(REJECT_REASONS, 0)
    rec = make_record(8, 1.0, 2.0, "INIT", None, None, 0.0, 0.0, {}, 0)
    assert rec["P_L"] is None and rec["q"] is None
    RECORD.validate(_roundtrip(rec))


def test_state_enum_becomes_its_name() -> None:
    import enum

    class S(enum.IntEnum):
        ACTIVE = 1

    assert make_record(0, 0, 0, S.ACTIVE, None, None, 0, 0, {}, 0)["state"] == "ACTIVE"


@pytest.mark.parametrize("mutate", [
    lambda r: r.pop("seq"),
    lambda r: r.update(omega="fast"),
    lambda r: r.update(beta_hat=[1.0, 2.0]),
    lambda r: r.update(seq=-1),
    lambda r: r["rejects"].pop("crc"),
    lambda r: r.update(dropped=1.5),
    lambda r: r.update(schema=99),
])
def test_schema_rejects_bad_records(mutate: Any) -> None:
    good = _roundtrip(make_record(1, 1.0, 2.0, "ACTIVE", _m(0.1, 100.0), _cmd(0.3), 0.0,
                                  1e-4, {}, 0))
    RECORD.validate(good)
    bad = copy.deepcopy(good)
    mutate(bad)
    with pytest.raises(jsonschema.ValidationError):
        RECORD.validate(bad)


def test_events_validate() -> None:
    ev = make_event(1, 3.0, 1.7e9, "fault", {"reason": "SWING_STATE stale", "x": float("nan")})
    EVENT.validate(_roundtrip(ev))
    assert _roundtrip(ev)["x"] is None
    with pytest.raises(jsonschema.ValidationError):
        EVENT.validate({k: v for k, v in ev.items() if k != "kind"})


def test_status_validates() -> None:
    from hil.telemetry.publisher import NullPublisher

    doc = {"schema": 1, "machine_id": "m", "t_wall": 1.0, "state": "ACTIVE",
           "telemetry": NullPublisher().counters()}
    STATUS.validate(doc)
    with pytest.raises(jsonschema.ValidationError):
        STATUS.validate({**doc, "telemetry": {"sent": 1}})

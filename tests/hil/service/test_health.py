"""The service's health record (hil/service/health.py): what CTRL_HEALTH, telemetry and the
status answer read, and what a J1939 node writes."""

from __future__ import annotations

from hil.can.codec import Codec
from hil.can.routes import source_of
from hil.service.health import BusState, Health


def test_health_starts_error_active_with_the_dbc_source_address() -> None:
    h = Health(j1939_address=source_of(Codec().frame_id("VALVE_CMD")))
    assert h.bus_state is BusState.ERROR_ACTIVE and not h.bus_off and not h.error_passive
    assert h.j1939_address == 0x21 and h.rej_source == 0 and not h.addr_lost
    d = h.as_dict()
    assert d["bus_state"] == "error_active" and d["j1939_address"] == 0x21


def test_bus_state_order_is_the_dbc_value_table() -> None:
    choices = Codec().db.specs["CTRL_HEALTH"].db_message.get_signal_by_name("bus_state").choices
    assert {int(k): str(v) for k, v in choices.items()} == {s.value: s.name for s in BusState}

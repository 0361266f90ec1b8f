"""``hil controller --lockstep --duration S`` stops after S seconds of wall time, with or
without sensor frames (it used to ignore --duration in lockstep and run until killed)."""

from __future__ import annotations

import threading

import pytest

import hil.app.assembly as assembly
import hil.commands.controller as controller_cmd
from hil.cli import main
from hil.service.service import ControllerService, ServiceConfig
from tests.hil.service.test_service import Rig

HANG_GUARD_S = 60.0  #: far longer than any --duration here: only a hang reaches it


def test_run_lockstep_returns_after_its_duration_without_frames() -> None:
    rig = Rig(ServiceConfig())
    done = threading.Event()

    def run() -> None:
        rig.svc.run_lockstep(duration_s=0.2)
        done.set()

    t = threading.Thread(target=run, daemon=True)
    t.start()
    try:
        assert done.wait(HANG_GUARD_S), "run_lockstep ignored duration_s"
    finally:
        rig.svc.stop_event.set()
        t.join(HANG_GUARD_S)
        rig.close()
    assert rig.svc.stats.ticks == 0  # no sensor set came: it stopped on the duration


def test_cli_lockstep_duration_ends_the_controller(monkeypatch: pytest.MonkeyPatch,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    services: list[ControllerService] = []

    class Recorded(ControllerService):
        def __init__(self, *a: object, **kw: object) -> None:
            super().__init__(*a, **kw)  # type: ignore[arg-type]
            services.append(self)

    monkeypatch.setattr(assembly, "ControllerService", Recorded)  # the one builder
    monkeypatch.setattr(controller_cmd, "setup_logging", lambda level: None)
    result: list[int] = []
    t = threading.Thread(target=lambda: result.append(main([
        "controller", "--interface", "virtual", "--channel", "lockstep-duration-test",
        "--lockstep", "--duration", "0.3", "--no-telemetry"])), daemon=True)
    t.start()
    t.join(HANG_GUARD_S)
    if t.is_alive():  # the bug: stop it so the test run goes on, then fail
        for s in services:
            s.stop_event.set()
        t.join(HANG_GUARD_S)
        pytest.fail("hil controller --lockstep --duration 0.3 did not stop by itself")
    assert result == [0], capsys.readouterr().err

"""A new parameter set from a calibration tool (ControllerService.request_params): taken whole
at the start of the next tick, before the controller steps; a set the controller refuses
changes nothing and the loop goes on; the change is an event naming who and old -> new."""

from __future__ import annotations

import dataclasses
import threading

from controller.params import ControllerParams
from controller.retune import RetuneError
from controller.types import Command, Measurement
from hil.service.service import State
from tests.hil.service.test_service import PARAMS, FixedController, Rig


class Retunable(FixedController):
    """The stand-in controller with ``set_params``: it logs when sets arrive vs. steps."""

    def __init__(self) -> None:
        super().__init__()
        self.log: list[str] = []
        self.refuse = False

    def set_params(self, params: ControllerParams) -> None:
        if self.refuse:
            raise RetuneError("parameter 'dt_s' cannot change while the controller runs")
        self.log.append(f"set k_w={params.k_w}")

    def step(self, m: Measurement) -> Command:
        self.log.append("step")
        return super().step(m)


def _rig() -> tuple[Rig, Retunable, list[tuple[str, dict]]]:
    r = Rig()
    ctrl = Retunable()
    r.svc.controller = ctrl
    events: list[tuple[str, dict]] = []
    r.svc.on_event = lambda kind, fields: events.append((kind, fields))
    return r, ctrl, events


def test_a_set_from_another_thread_is_taken_at_the_next_tick_before_the_step() -> None:
    r, ctrl, events = _rig()
    try:
        r.tick()
        r.tick()
        assert r.svc.state is State.ACTIVE
        new = dataclasses.replace(PARAMS, k_w=PARAMS.k_w + 1.0)
        done: list[tuple[bool, str]] = []
        t = threading.Thread(target=r.svc.request_params,
                             args=(new, "xcp master 0xF1", lambda ok, why: done.append((ok, why))))
        t.start()
        t.join()
        assert r.svc.params is PARAMS and ctrl.log == ["step", "step"]  # not before a tick
        r.tick()
        assert ctrl.log[2:] == [f"set k_w={new.k_w}", "step"]
        assert r.svc.params is new and done == [(True, "")]
        _kind, fields = next(e for e in events if e[0] == "params")
        assert fields["who"] == "xcp master 0xF1"
        assert fields["changes"] == {"k_w": [PARAMS.k_w, new.k_w]}
        assert fields["seq"] == 2  # the tick (its record's seq) that ran first on the new set
    finally:
        r.close()


def test_a_refused_set_changes_nothing_and_the_loop_goes_on() -> None:
    r, ctrl, events = _rig()
    try:
        r.tick()
        ctrl.refuse = True
        done: list[tuple[bool, str]] = []
        r.svc.request_params(dataclasses.replace(PARAMS, dt_s=0.01), "tool",
                             lambda ok, why: done.append((ok, why)))
        r.tick()
        r.tick()
        assert r.svc.params is PARAMS and r.svc.state is State.ACTIVE
        assert done and done[0][0] is False and "dt_s" in done[0][1]
        assert [k for k, _ in events if k.startswith("params")] == ["params_refused"]
    finally:
        r.close()


def test_only_the_newest_set_not_yet_taken_is_applied() -> None:
    r, ctrl, _ = _rig()
    try:
        r.tick()
        a = dataclasses.replace(PARAMS, k_w=1.0)
        b = dataclasses.replace(PARAMS, k_w=2.0)
        r.svc.request_params(a, "tool")
        r.svc.request_params(b, "tool")
        r.tick()
        assert [x for x in ctrl.log if x.startswith("set")] == ["set k_w=2.0"]
        assert r.svc.params is b
    finally:
        r.close()

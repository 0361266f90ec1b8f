"""Nothing slow shares the tick thread's CPU while the real-time demo's first ticks run: the
plant process (seconds of imports and compilation in a fresh install) is started on the
plant's CPU, not on the controller's one it would inherit from the pinned main thread."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path
from typing import ClassVar

import pytest

import hil.harness.demo as demo
from controller.params import load_controller_params
from plant_emulator.scenario import load_scenario

pytestmark = [pytest.mark.skipif(
    not hasattr(os, "sched_getaffinity") or len(os.sched_getaffinity(0)) < 2,
    reason="needs two CPUs and Linux's affinity calls"), pytest.mark.realtime]


class _ExitedPlant:
    """A stand-in for the plant process: notes the CPUs it was started with, then has
    exited (code 1) at once, so the demo ends with what it has."""

    spawned_on: ClassVar[list[set[int]]] = []

    def __init__(self, *_a: object, **_kw: object) -> None:
        self.spawned_on.append(os.sched_getaffinity(0))
        self.returncode = 1

    def poll(self) -> int:
        return 1

    def wait(self, timeout: float | None = None) -> int:
        return 1

    def terminate(self) -> None:
        pass

    def kill(self) -> None:
        pass


def test_the_plant_process_starts_on_the_plant_cpu(tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    plant_cpu, _ctrl_cpu = demo.demo_cpus()
    before = os.sched_getaffinity(0)
    _ExitedPlant.spawned_on = []
    real = subprocess.Popen

    def popen(cmd: list[str], *a: object, **kw: object) -> object:
        if "emulator" in cmd:  # the plant process; anything else (ctypes, ...) is real
            return _ExitedPlant()
        return real(cmd, *a, **kw)  # type: ignore[call-overload]

    monkeypatch.setattr(demo.subprocess, "Popen", popen)
    res = demo.run_demo(load_scenario("paper-flat"), "arc", load_controller_params(),
                        out_dir=tmp_path)
    assert _ExitedPlant.spawned_on == [{plant_cpu}]
    assert os.sched_getaffinity(0) == before  # this thread's CPUs as they were
    assert res.run.metrics["complete"] is False and res.emulator.failed


def test_spawn_affinity_is_the_childs_and_restored(tmp_path: Path) -> None:
    cpus = sorted(os.sched_getaffinity(0))
    before = os.sched_getaffinity(0)
    with demo.spawn_affinity(cpus[0]):
        out = subprocess.run(["grep", "Cpus_allowed_list", "/proc/self/status"],
                             capture_output=True, text=True, check=True).stdout
    assert out.split()[-1] == str(cpus[0])
    assert os.sched_getaffinity(0) == before
    with demo.spawn_affinity(-1):  # no pinning asked: nothing changes
        assert os.sched_getaffinity(0) == before


def test_the_control_law_is_warmed_up_before_the_first_tick(tmp_path: Path,
                                                            monkeypatch: pytest.MonkeyPatch
                                                            ) -> None:
    """The controller's first reset and step (first-call costs) run before the service's
    loop starts, on a copy: the service's own controller is first reset by the loop."""
    from controller.factory import make_controller
    from hil.service.service import ControllerService

    params = load_controller_params()
    cls = type(make_controller("arc", params))
    seen: list[str] = []
    step, loop = cls.step, ControllerService.run_realtime

    def spy_step(self, m):  # type: ignore[no-untyped-def]
        seen.append("step")
        return step(self, m)

    def spy_loop(self, *a, **kw):  # type: ignore[no-untyped-def]
        seen.append("loop")
        return loop(self, *a, **kw)

    real = subprocess.Popen

    def popen(cmd: list[str], *a: object, **kw: object) -> object:
        if "emulator" in cmd:
            return _ExitedPlant()
        return real(cmd, *a, **kw)  # type: ignore[call-overload]

    monkeypatch.setattr(cls, "step", spy_step)
    monkeypatch.setattr(ControllerService, "run_realtime", spy_loop)
    monkeypatch.setattr(demo.subprocess, "Popen", popen)
    demo.run_demo(load_scenario("paper-flat"), "arc", params, out_dir=tmp_path)
    assert seen[:2] == ["step", "loop"]

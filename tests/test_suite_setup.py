"""How the test run itself is set up (tests/conftest.py, pyproject.toml's pytest options,
.ci/run): the xdist groups, the long soak left out of the default run but run by CI, and
``hil_cli`` (a ``hil`` command in this process)."""

from __future__ import annotations

import fcntl
import os
import shlex
import sys
from pathlib import Path

import pytest

from tests.conftest import (
    RAN_RAISED,
    REALTIME_GROUP,
    REALTIME_NICE_STEP,
    CliTimeoutError,
    _run_lock,
    raised_priority,
    xdist_group_of,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

REPO = Path(__file__).resolve().parents[1]
#: this thread's nice value outside a test (read when the module is collected)
NICE_OUTSIDE = os.getpriority(os.PRIO_PROCESS, 0)


@pytest.fixture(scope="module")
def shared_by_this_module() -> str:
    """A module-scoped fixture: the tests using it belong on one worker."""
    return "shared"


@pytest.mark.realtime
def test_a_realtime_test_is_in_the_realtime_group(request: pytest.FixtureRequest) -> None:
    assert xdist_group_of(request.node) == REALTIME_GROUP
    if request.config.pluginmanager.hasplugin("xdist"):
        assert request.node.get_closest_marker("xdist_group").args == (REALTIME_GROUP,)


def test_tests_sharing_a_module_fixture_share_a_group(request: pytest.FixtureRequest,
                                                      shared_by_this_module: str) -> None:
    assert xdist_group_of(request.node) == "tests/test_suite_setup.py::shared_by_this_module"


def test_any_other_test_may_run_on_any_worker(request: pytest.FixtureRequest,
                                              tmp_path: Path) -> None:
    assert xdist_group_of(request.node) is None  # pytest's own fixtures do not group
    assert request.node.get_closest_marker("xdist_group") is None


def test_the_default_run_is_parallel_and_leaves_the_long_checks_out() -> None:
    ini = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["pytest"]["ini_options"]
    opts = shlex.split(ini["addopts"])
    assert opts[opts.index("--dist") + 1] == "loadgroup" and "-n" in opts
    assert opts[opts.index("-m") + 1] == "not soak_long and not identify_long"
    for marker in ("realtime", "soak_long", "identify_long"):
        assert any(m.startswith(f"{marker}:") for m in ini["markers"]), marker


def test_auto_gives_one_worker_more_than_cpus_unless_xdists_setting_says(
        request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> None:
    from tests.conftest import EXTRA_WORKERS, pytest_xdist_auto_num_workers

    monkeypatch.delenv("PYTEST_XDIST_AUTO_NUM_WORKERS", raising=False)
    cpus = len(os.sched_getaffinity(0))
    assert pytest_xdist_auto_num_workers(request.config) == cpus + EXTRA_WORKERS >= 2
    monkeypatch.setenv("PYTEST_XDIST_AUTO_NUM_WORKERS", "1")
    assert pytest_xdist_auto_num_workers(request.config) is None  # pytest-xdist's own reads it
    if request.config.pluginmanager.hasplugin("xdist"):
        assert request.config.hook.pytest_xdist_auto_num_workers(config=request.config) == 1


def test_ci_runs_the_long_checks() -> None:
    lines = [shlex.split(line) for line in (REPO / ".ci" / "run").read_text().splitlines()
             if "pytest" in line and not line.lstrip().startswith(("#", "echo"))]
    marks = [w[i + 1] for w in lines for i in range(len(w) - 1) if w[i] == "-m"]
    assert "soak_long or identify_long" in marks, lines


def test_the_kernels_and_every_loop_kind_are_loaded_before_the_first_test() -> None:
    """The session fixture ``compiled_kernels`` (autouse) loaded them in this process."""
    from controller import jit
    from controller.params import load_controller_params
    from hil.sim import compiled_loop
    from tests.conftest import LOADED_AT_START, LOOP_KINDS

    if not jit.enabled():
        pytest.skip("numba switched off")
    assert "k" in jit._loaded and "k" in compiled_loop._compiled  # (no call here loads them)
    kinds = {(c, load_controller_params(p).conditioned) for c, p in LOOP_KINDS}
    assert kinds == {("arc", True), ("arc", False), ("pi", False)}
    assert kinds <= LOADED_AT_START


def _try_lock(path: Path, how: int) -> bool:
    """Whether this run's lock ``path`` can be taken ``how`` right now (a new open file)."""
    with open(path, "a+b") as fh:
        try:
            fcntl.flock(fh, how | fcntl.LOCK_NB)
        except BlockingIOError:
            return False
        fcntl.flock(fh, fcntl.LOCK_UN)
        return True


@pytest.mark.realtime
def test_a_realtime_test_runs_at_raised_priority_or_holds_the_runs_lock_alone(
        request: pytest.FixtureRequest) -> None:
    raised = request.node.stash[RAN_RAISED]
    if raised:  # the other workers go on; this thread (and what it starts) comes first
        assert os.getpriority(os.PRIO_PROCESS, 0) == NICE_OUTSIDE + REALTIME_NICE_STEP
    lock = _run_lock(request.config)
    if lock is None:
        pytest.skip("not an xdist worker")
    # alone: no other test may start or run meanwhile; raised: the others run on beside it
    assert _try_lock(lock, fcntl.LOCK_SH) is raised


def test_raised_priority_is_put_back_afterwards_or_not_taken_at_all() -> None:
    before = os.getpriority(os.PRIO_PROCESS, 0)
    with raised_priority(REALTIME_NICE_STEP) as raised:
        inside = os.getpriority(os.PRIO_PROCESS, 0)
    assert os.getpriority(os.PRIO_PROCESS, 0) == before
    assert inside == (before + REALTIME_NICE_STEP if raised else before)
    with raised_priority(0) as raised:  # a test that is not realtime keeps its priority
        assert not raised and os.getpriority(os.PRIO_PROCESS, 0) == before


def test_other_tests_share_the_runs_lock(request: pytest.FixtureRequest) -> None:
    lock = _run_lock(request.config)
    if lock is None:
        pytest.skip("not an xdist worker")
    assert _try_lock(lock, fcntl.LOCK_SH) and not _try_lock(lock, fcntl.LOCK_EX)


def test_hil_cli_gives_the_exit_code_and_output_of_argparse_and_of_main(hil_cli) -> None:
    res = hil_cli("simulate", "--seed", "-1")
    assert res.returncode == 2 and "--seed" in res.stderr and res.stdout == ""
    res = hil_cli("dbc", "busload", "--help")
    assert res.returncode == 0 and "usage: hil dbc busload" in res.stdout
    res = hil_cli("dbc", "show")
    assert res.returncode == 0 and "VALVE_CMD" in res.stdout


def test_hil_cli_stops_a_command_that_runs_too_long(hil_cli) -> None:
    with pytest.raises(CliTimeoutError, match=r"ran longer than 0\.5 s"):
        hil_cli("controller", "--interface", "virtual", "--channel", "hil-cli-timeout",
                "--no-telemetry", "--duration", "60", timeout_s=0.5)


@pytest.fixture()
def main_that_loses_the_first_stop(monkeypatch: pytest.MonkeyPatch) -> None:
    """``hil.cli.main`` replaced by a command that loses the first stop (as one raised while a
    garbage-collector callback runs is) and then runs on for 5 s."""
    import contextlib
    import time

    import hil.cli

    def main(_argv: list[str]) -> int:
        with contextlib.suppress(CliTimeoutError):
            time.sleep(5.0)
        end = time.monotonic() + 5.0
        while time.monotonic() < end:
            time.sleep(0.01)
        return 0

    monkeypatch.setattr(hil.cli, "main", main)


def test_hil_cli_stops_a_command_that_lost_the_first_stop(main_that_loses_the_first_stop,
                                                          hil_cli) -> None:
    with pytest.raises(CliTimeoutError, match=r"ran longer than 0\.2 s"):
        hil_cli("controller", timeout_s=0.2)


def test_the_cpu_profile_records_each_tests_cpu_and_interpreters_when_asked(
        pytester: pytest.Pytester, monkeypatch: pytest.MonkeyPatch) -> None:
    """``SWING_HIL_TEST_CPU=FILE``: each test's CPU, its children's (counted when reaped) and
    the interpreters it started land in ``FILE.main`` (no xdist here); off unless set."""
    import json
    import subprocess

    from tests.conftest import CPU_PROFILE_ENV

    pytester.makeconftest("from tests.conftest import pytest_configure  # noqa: F401\n")
    pytester.makepyfile(test_cpu="""
        import subprocess, sys, time

        def test_busy():
            end = time.process_time() + 0.2
            while time.process_time() < end:
                pass

        def test_child():
            code = "import time\\nend = time.process_time() + 0.3\\n" \\
                   "while time.process_time() < end: pass"
            subprocess.run([sys.executable, "-c", code], check=True)
        """)
    out = pytester.path / "cpu"
    popen_init = subprocess.Popen.__init__  # (this run's own counter, when profiled itself)
    monkeypatch.setenv(CPU_PROFILE_ENV, str(out))
    pytester.runpytest("-p", "no:xdist", "-p", "no:cacheprovider").assert_outcomes(passed=2)
    doc = json.loads(Path(f"{out}.main").read_text())
    busy, child = doc["tests"]["test_cpu.py::test_busy"], doc["tests"]["test_cpu.py::test_child"]
    assert busy["self_s"] >= 0.2 and busy["children_s"] == 0.0 and busy["spawns"] == 0
    assert child["children_s"] >= 0.3 and child["spawns"] == 1
    assert doc["total_self_s"] >= busy["self_s"] and doc["total_children_s"] >= 0.3
    assert subprocess.Popen.__init__ is popen_init  # the counter taken away again
    monkeypatch.delenv(CPU_PROFILE_ENV)
    Path(f"{out}.main").unlink()
    pytester.runpytest("-p", "no:xdist", "-p", "no:cacheprovider").assert_outcomes(passed=2)
    assert not Path(f"{out}.main").exists()  # off unless asked for


def test_the_realtime_group_starts_first_then_the_slow_units_largest_first(
        pytester: pytest.Pytester) -> None:
    """The order the workers of a loadgroup run see: realtime, then slow, then the rest; each
    class by its unit's size (xdist's own reordering is off in pyproject.toml's addopts)."""
    from tests.conftest import start_order

    pytester.makepyfile(test_order="""
        import pytest

        def test_a(): pass

        @pytest.mark.xdist_group("pair")
        def test_b(): pass

        @pytest.mark.xdist_group("pair")
        def test_c(): pass

        @pytest.mark.slow
        def test_d(): pass

        @pytest.mark.realtime
        @pytest.mark.xdist_group("realtime")
        def test_e(): pass

        @pytest.mark.xdist_group("trio")
        @pytest.mark.parametrize("n", [1, 2, 3])
        def test_f(n): pass
        """)
    items, _rec = pytester.inline_genitems("-p", "no:cacheprovider", "-W",
                                           "ignore::pytest.PytestUnknownMarkWarning")
    assert [i.name for i in start_order(items)] == [
        "test_e", "test_d", "test_f[1]", "test_f[2]", "test_f[3]", "test_b", "test_c", "test_a"]
    ini = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["pytest"]["ini_options"]
    assert "--no-loadscope-reorder" in shlex.split(ini["addopts"])

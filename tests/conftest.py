"""Top-level pytest hooks: the `vcan` marker skips tests unless a real SocketCAN vcan0 exists;
the run is split over pytest-xdist workers (pyproject.toml addopts: ``-n auto`` (one per CPU
and one more, at most 4) ``--dist loadgroup``) with the real-time tests kept together on one
worker, at raised priority where permitted (else alone); the compiled kernels are loaded
once per worker; ``hil_cli`` runs a ``hil`` command in this process. ``-n 0`` runs everything
in this one process.

Fixtures of individual areas live in their own conftest files (e.g. tests/vcan/conftest.py).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import signal
import tempfile
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

pytest_plugins = ["pytester"]  # tests/vcan/test_vcan_smoke.py checks the skip logic below

VCAN_CHANNEL = "vcan0"
VCAN_SKIP_REASON = (
    "needs a real SocketCAN interface vcan0; run tools/vcan-vm -- python -m pytest -m vcan "
    "tests/vcan (boots a VM with vcan0), or create vcan0 on this host: "
    "sudo ip link add dev vcan0 type vcan && sudo ip link set up vcan0 (see README, "
    "docs/vcan-vm.md)"
)


def vcan_available(channel: str = VCAN_CHANNEL) -> bool:
    """True if the network interface `channel` exists (Linux sysfs)."""
    return Path("/sys/class/net", channel).exists()


#: the pytest-xdist group of every ``realtime`` test: one worker runs them one after another
REALTIME_GROUP = "realtime"
#: fixture scopes that are set up once per worker: a test module whose tests share one is kept
#: on one worker, so its (often expensive) set-up runs once
_SHARED_SCOPES = frozenset({"module", "package"})


def xdist_group_of(item: pytest.Item) -> str | None:
    """The pytest-xdist group ``item`` belongs to, or None (any worker may run it).

    ``realtime`` tests (wall-clock or lateness-sensitive runs) form one group, so no two of
    them compete for the CPUs. The tests of a module that share a module- or package-scoped
    fixture of this test tree form one group per fixture, so that fixture is set up once
    (a fleet of controller processes, a browser, the fault matrix), not once per worker."""
    if item.get_closest_marker("realtime") is not None:
        return REALTIME_GROUP
    defs = getattr(getattr(item, "_fixtureinfo", None), "name2fixturedefs", {})
    for name in sorted(defs):
        for fdef in defs[name]:
            # baseid: the test file or folder that defines it ("" for pytest's own fixtures)
            if fdef.scope in _SHARED_SCOPES and fdef.baseid:
                return f"{fdef.baseid}::{name}"
    return None


#: workers beyond one per CPU (``-n auto``; ``--maxprocesses`` caps the sum): many tests wait on
#: a process, a socket or the wall clock, and a worker that waits leaves its CPU to the others
EXTRA_WORKERS = 1


def pytest_xdist_auto_num_workers(config: pytest.Config) -> int | None:
    """``-n auto``: one worker per CPU this process may run on, plus :data:`EXTRA_WORKERS`;
    ``PYTEST_XDIST_AUTO_NUM_WORKERS`` (pytest-xdist's own setting) still decides when set."""
    if os.environ.get("PYTEST_XDIST_AUTO_NUM_WORKERS") or not hasattr(os, "sched_getaffinity"):
        return None
    return len(os.sched_getaffinity(0)) + EXTRA_WORKERS


def _lock_path(uid: str) -> Path:
    """The lock file of the xdist run ``uid`` (its gate: the same name + ``.gate``)."""
    return Path(tempfile.gettempdir()) / f"swing-hil-tests-{uid}.lock"


def _run_lock(config: pytest.Config) -> Path | None:
    """The lock file the workers of this one run share (None outside an xdist worker): keyed
    on xdist's run id, so two runs (two people in one checkout) never wait for each other."""
    uid = getattr(config, "workerinput", {}).get("testrunuid")
    return None if uid is None else _lock_path(uid)


def pytest_configure(config: pytest.Config) -> None:
    """The controller process of an xdist run names the run (xdist's ``--testrunuid``, given
    to every worker), so that it can remove the run's lock files at the end; with
    :data:`CPU_PROFILE_ENV` set, each process records its tests' CPU (:class:`CpuProfile`)."""
    if getattr(config, "workerinput", None) is None and hasattr(config.option, "testrunuid") \
            and config.option.testrunuid is None:
        config.option.testrunuid = uuid.uuid4().hex
    path = os.environ.get(CPU_PROFILE_ENV)
    if path:
        worker = getattr(config, "workerinput", {}).get("workerid", "main")
        config.pluginmanager.register(CpuProfile(f"{path}.{worker}"), "swing-hil-cpu-profile")


#: the nice step a ``realtime`` test runs at where this run may raise priorities (root or
#: CAP_SYS_NICE): the threads and processes it starts inherit it, so neither the other workers'
#: tests nor a CPU hog beside the run hold its loops back, and the other workers go on meanwhile
#: (Linux: a thread's nice value; a larger weight under the CFS scheduler)
REALTIME_NICE_STEP = -10
#: whether a test ran at raised priority (set by :func:`pytest_runtest_protocol`)
RAN_RAISED = pytest.StashKey[bool]()


@contextlib.contextmanager
def raised_priority(step: int) -> Iterator[bool]:
    """The calling thread's nice value lowered by ``step`` while inside (True), and put back
    after; False (nothing changed) where the system does not permit it."""
    if step == 0 or not hasattr(os, "setpriority"):
        yield False
        return
    before = os.getpriority(os.PRIO_PROCESS, 0)
    try:
        os.setpriority(os.PRIO_PROCESS, 0, before + step)
    except PermissionError:
        yield False
        return
    try:
        yield True
    finally:
        os.setpriority(os.PRIO_PROCESS, 0, before)


@contextlib.contextmanager
def _holding_the_run_lock(lock: Path, exclusive: bool) -> Iterator[None]:
    """The run's lock held shared, or exclusively after taking the gate (a second lock) so
    that no new test starts while an exclusive holder waits for the running ones to end."""
    with open(f"{lock}.gate", "a+b") as gate, open(lock, "a+b") as main:
        fcntl.flock(gate, fcntl.LOCK_EX)
        try:
            fcntl.flock(main, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
        finally:
            if not exclusive:
                fcntl.flock(gate, fcntl.LOCK_UN)
        try:
            yield
        finally:
            fcntl.flock(main, fcntl.LOCK_UN)
            if exclusive:
                fcntl.flock(gate, fcntl.LOCK_UN)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None):
    """A ``realtime`` test (with its fixtures) gets the CPUs a real-time run is made for: at
    raised priority (:data:`REALTIME_NICE_STEP`) where permitted, while the other workers go
    on; elsewhere alone: no other worker runs a test meanwhile. Every other test holds the
    run's lock shared, a realtime test without raised priority exclusively."""
    lock = _run_lock(item.config)
    realtime = item.get_closest_marker("realtime") is not None
    with contextlib.ExitStack() as stack:
        raised = stack.enter_context(raised_priority(REALTIME_NICE_STEP if realtime else 0))
        item.stash[RAN_RAISED] = raised
        if lock is not None and not raised:
            stack.enter_context(_holding_the_run_lock(lock, exclusive=realtime))
        yield


def pytest_sessionfinish(session: pytest.Session) -> None:
    """The controller process of an xdist run removes the workers' lock files."""
    uid = getattr(session.config.option, "testrunuid", None)
    if getattr(session.config, "workerinput", None) is None and uid:
        for suffix in ("", ".gate"):
            Path(f"{_lock_path(uid)}{suffix}").unlink(missing_ok=True)


#: the order work units start in: the realtime group, then units with a ``slow`` test, then
#: the rest (:func:`start_order`)
START_FIRST = ("realtime", "slow")


def _unit_of(item: pytest.Item) -> str:
    """The pytest-xdist work unit of ``item`` under ``--dist loadgroup``: its group, or itself."""
    mark = item.get_closest_marker("xdist_group")
    if mark is None:
        return item.nodeid
    return str(mark.args[0] if mark.args else mark.kwargs.get("name", "default"))


def start_order(items: list[pytest.Item]) -> list[pytest.Item]:
    """``items`` in the order their work units should start (pyproject.toml's addopts turn
    xdist's own reordering off, ``--no-loadscope-reorder``): the realtime group first (one
    worker runs it from the start while the others share the rest), then every unit with a
    ``slow`` test (a long test started last would end the run on one worker alone), each class
    by its size, largest first (xdist's own rule), in collection order on a tie."""
    units: dict[str, list[pytest.Item]] = {}
    for item in items:
        units.setdefault(_unit_of(item), []).append(item)

    def rank(unit: list[pytest.Item]) -> int:
        return min((i for i, mark in enumerate(START_FIRST)
                    for item in unit if item.get_closest_marker(mark) is not None),
                   default=len(START_FIRST))

    ordered = sorted(units.values(), key=lambda unit: (rank(unit), -len(unit)))
    return [item for unit in ordered for item in unit]


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Mark every `vcan` test as skipped when vcan0 does not exist here, and put every test
    that needs it into its pytest-xdist group (:func:`xdist_group_of`; with xdist installed),
    the groups in their :func:`start_order` (on the workers of a ``--dist loadgroup`` run)."""
    xdist = config.pluginmanager.hasplugin("xdist")
    for item in items if xdist else ():
        group = xdist_group_of(item)
        if group is not None and item.get_closest_marker("xdist_group") is None:
            item.add_marker(pytest.mark.xdist_group(group))
    if getattr(config.option, "loadgroup", False):  # an xdist worker of a loadgroup run
        items[:] = start_order(items)
    if vcan_available(VCAN_CHANNEL):
        return
    skip = pytest.mark.skip(reason=VCAN_SKIP_REASON)
    for item in items:
        if item.get_closest_marker("vcan") is not None:
            item.add_marker(skip)


#: ``SWING_HIL_TEST_CPU=FILE``: each test process writes the CPU time of every test (and of the
#: fixtures it set up) to ``FILE`` with the process's name appended (``FILE.gw0``, ...), JSON;
#: off unless set (how to rank the suite's tests by CPU: docs/testing.md, the suite section)
CPU_PROFILE_ENV = "SWING_HIL_TEST_CPU"


def _cpu_s() -> tuple[float, float]:
    """(this process's user+sys CPU [s], that of its reaped children and their descendants [s])."""
    import resource

    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(
        resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime, kids.ru_utime + kids.ru_stime


class CpuProfile:
    """Per test: the CPU of this process and of the children reaped meanwhile (a child is
    counted when it is reaped: one a module-scoped fixture keeps counts at that module's last
    teardown), the interpreters it started (``sys.executable`` or ``python*`` through
    ``subprocess`` or multiprocessing's spawn) and the CPU of each fixture's set-up."""

    def __init__(self, path: str) -> None:
        self.path = path
        self.tests: dict[str, dict[str, float]] = {}
        self.fixtures: dict[str, dict[str, float]] = {}
        self.spawns = 0
        self.start = _cpu_s()
        self._undo: list[Callable[[], None]] = []
        self._patch_spawns()

    def _patch_spawns(self) -> None:
        """Count the Python interpreters this process starts (a wrapper around Popen)."""
        import subprocess
        import sys

        profile, popen_init = self, subprocess.Popen.__init__

        def counting_init(popen, args, *a, **kw):  # type: ignore[no-untyped-def]
            argv = [args] if isinstance(args, (str, bytes, os.PathLike)) else list(args)
            first = os.fsdecode(kw.get("executable") or argv[0]).split()[0] if argv else ""
            if first == sys.executable or Path(first).name.startswith(("python", "hil")):
                profile.spawns += 1
            popen_init(popen, args, *a, **kw)

        subprocess.Popen.__init__ = counting_init  # type: ignore[method-assign]
        self._undo.append(lambda: setattr(subprocess.Popen, "__init__", popen_init))
        try:
            from multiprocessing import util
        except ImportError:  # pragma: no cover
            return
        spawnv = util.spawnv_passfds

        def counting_spawnv(path, args, passfds):  # type: ignore[no-untyped-def]
            profile.spawns += 1
            return spawnv(path, args, passfds)

        util.spawnv_passfds = counting_spawnv
        self._undo.append(lambda: setattr(util, "spawnv_passfds", spawnv))

    def write(self) -> None:
        """The whole record, as JSON, to ``path``."""
        import json

        end = _cpu_s()
        Path(self.path).write_text(json.dumps({
            "total_self_s": end[0] - self.start[0], "total_children_s": end[1] - self.start[1],
            "tests": self.tests, "fixtures": self.fixtures}, indent=1))


    @pytest.hookimpl(hookwrapper=True)
    def pytest_fixture_setup(self, fixturedef: pytest.FixtureDef):  # type: ignore[no-untyped-def]
        """The CPU of each fixture's set-up, summed by fixture."""
        before = _cpu_s()
        yield
        after = _cpu_s()
        key = f"{fixturedef.baseid}::{fixturedef.argname} ({fixturedef.scope})"
        rec = self.fixtures.setdefault(key, {"self_s": 0.0, "children_s": 0.0, "setups": 0})
        rec["self_s"] += after[0] - before[0]
        rec["children_s"] += after[1] - before[1]
        rec["setups"] += 1

    @pytest.hookimpl(hookwrapper=True, tryfirst=True)
    def pytest_runtest_protocol(self, item: pytest.Item):  # type: ignore[no-untyped-def]
        """The CPU of each test, its set-up and teardown included."""
        before, spawns = _cpu_s(), self.spawns
        yield
        after = _cpu_s()
        self.tests[item.nodeid] = {"self_s": after[0] - before[0],
                                   "children_s": after[1] - before[1],
                                   "spawns": self.spawns - spawns}

    def pytest_sessionfinish(self) -> None:
        """The record written at the end of this process's run."""
        self.write()

    def pytest_unconfigure(self) -> None:
        """The interpreter-counting wrappers taken away again."""
        while self._undo:
            self._undo.pop()()


@pytest.fixture(autouse=True)
def _restore_root_logging():
    """A command run in-process (``hil.cli.main``) may set up the root logger; give the next
    test the root logger's handlers and level as they were before."""
    import logging

    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    yield
    root.handlers[:] = handlers
    root.setLevel(level)


#: the kinds of batch loop the tests run (controller, parameter set): numba compiles one
#: machine code per kind (the plain ARC and PI, and ARC-N on conditioned measurements)
LOOP_KINDS = (("arc", "arc-n"), ("arc", "arc-paper"), ("pi", "arc-paper"))
#: the loop kinds (hil.sim.batch's keys) :func:`compiled_kernels` loaded at the session start
LOADED_AT_START: set[tuple[str, bool]] = set()


@pytest.fixture(scope="session", autouse=True)
def compiled_kernels(request: pytest.FixtureRequest) -> None:
    """The numba kernels (controller step, plant RK4 and grids, the batch loop of each kind in
    :data:`LOOP_KINDS`) compiled or loaded from numba's on-disk cache once per test process
    (each xdist worker), before its first test: no test pays for them, whichever runs first,
    and in a fresh checkout the ``hil`` processes the tests start find them compiled
    (docs/tuning.md §4). With ``SWING_HIL_JIT=0`` nothing is compiled. A run of only `vcan`
    tests (the qemu VM, .ci/vcan-part.sh) loads just the step and plant kernels the host
    compiled for it: compiling the batch loops under software emulation takes many minutes."""
    import inspect

    from controller import jit
    from controller.params import load_controller_params
    from hil.sim import batch, compiled_loop
    from plant_emulator.plant import compiled_kernels as plant_kernels
    from plant_emulator.scenario import load_scenario

    jit.kernels()
    plant_kernels()
    items = request.session.items
    if items and all(item.get_closest_marker("vcan") is not None for item in items):
        return
    compiled_loop.compiled()
    plant_dt = inspect.signature(batch.run_batch).parameters["plant_dt"].default
    scenario = load_scenario("const-flat")
    for controller, params in LOOP_KINDS:
        batch.load_loop(scenario, controller, load_controller_params(params), plant_dt)
    LOADED_AT_START.update(batch._LOADED)


@dataclass(frozen=True)
class CliRun:
    """What a ``hil`` command run in this process gave: its exit code and its output."""

    returncode: int
    stdout: str
    stderr: str


#: longest an in-process command may take [s] before its test fails (a command that should
#: have refused its input at once and instead runs)
CLI_TIMEOUT_S = 120.0
#: after :data:`CLI_TIMEOUT_S`, the stop is raised again this often [s]: an exception raised by
#: a signal handler while a garbage-collector callback runs is only reported, not raised
CLI_TIMEOUT_REPEAT_S = 0.5


class CliTimeoutError(BaseException):
    """An in-process ``hil`` command ran longer than :data:`CLI_TIMEOUT_S` (a BaseException:
    no ``except Exception`` of the command swallows it)."""


@pytest.fixture()
def hil_cli(capsys: pytest.CaptureFixture[str]) -> Callable[..., CliRun]:
    """``hil_cli("simulate", "--seed", "-1")``: runs ``hil.cli.main`` in this process and
    returns its exit code (argparse's ``SystemExit`` included) and what it printed. An
    exception that escapes ``main`` (what a user would see as a traceback) fails the test."""
    from hil.cli import main

    def run(*args: str, timeout_s: float = CLI_TIMEOUT_S) -> CliRun:
        def too_long(_sig: int, _frame: object) -> None:
            raise CliTimeoutError(f"hil {' '.join(args)} ran longer than {timeout_s:g} s")

        capsys.readouterr()
        old = signal.signal(signal.SIGALRM, too_long)
        signal.setitimer(signal.ITIMER_REAL, timeout_s, CLI_TIMEOUT_REPEAT_S)
        try:
            code = main(list(args))
        except SystemExit as exc:  # argparse: --help (0) and usage errors (2)
            code = exc.code if isinstance(exc.code, int) else int(exc.code is not None)
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0.0)
            signal.signal(signal.SIGALRM, old)
        out, err = capsys.readouterr()
        return CliRun(int(code), out, err)

    return run

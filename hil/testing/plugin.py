"""The swing-hil pytest plugin (registered by hil/testing/entry.py once asked for):

- ``rig_config``: the :class:`~hil.testing.rig.RigConfig` of a test, from the command line
  (``--hil-interface``, ``--hil-channel``, ``--hil-realtime``, ``--hil-mode``) and the test's
  ``@pytest.mark.hil(scenario=..., params=..., sensors=..., machine=..., duration_s=...,
  mode=..., seed=..., controller=...)`` (the nearest marker wins); override the fixture in a
  conftest.py for a project's own defaults;
- ``rig``: a :class:`~hil.testing.rig.Rig` of that configuration in the test's own temporary
  folder on a bus channel of its own (so pytest-xdist workers never share one), closed when
  the test ends however it ends (a failure, an error, Ctrl-C): its bus nodes shut down, its
  channel folder removed, a real-time plant process ended;
- ``rig_factory``: module-scoped, ``rig_factory(**keywords)`` makes rigs that several tests
  of the module look at (one run, one expectation per test: a fault matrix), the module's
  markers and the keywords on top of the command line's configuration, all closed when the
  module's last test ends;
- ``--hil-report DIR``: each rig test's files and junit properties, one HTML summary per
  session (hil/testing/report.py).
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from hil.testing.rig import Rig, RigConfig, config_from

__all__ = ["rig", "rig_config", "rig_factory"]

_PHASES = pytest.StashKey[dict[str, Any]]()
#: on a module node: the rigs its ``rig_factory`` made
_FACTORY_RIGS = pytest.StashKey[list[Rig]]()
#: on a test item: how many checks each factory rig held when the test's call began
_CHECKS_AT = pytest.StashKey[dict[int, int]]()
#: the user property that marks a test as a rig test (its value: the rig's bus channel)
RIG_PROPERTY = "hil_rig"


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", "hil(**config): the rig's configuration for this test (hil.testing.rig."
        "RigConfig: scenario, params, controller, sensors, machine, seed, duration_s, mode, "
        "interface, channel)")
    report = config.getoption("hil_report", None)
    if report:
        config.pluginmanager.register(
            _Summary(Path(report).resolve(), worker=hasattr(config, "workerinput")),
            "swing_hil.summary")


class _Summary:
    """The session's rig tests for the HTML summary (on the controller, not on a worker)."""

    def __init__(self, root: Path, worker: bool) -> None:
        self.root = root
        self.worker = worker
        self.rows: dict[str, dict[str, Any]] = {}

    def pytest_runtest_logreport(self, report: pytest.TestReport) -> None:
        props = list(report.user_properties)
        if not any(name == RIG_PROPERTY for name, _ in props):
            return
        row = self.rows.setdefault(report.nodeid, {"nodeid": report.nodeid, "outcome": "passed",
                                                   "duration_s": 0.0, "message": "",
                                                   "properties": []})
        row["duration_s"] += report.duration
        if report.failed:
            row["outcome"] = "failed" if report.when == "call" else "error"
            row["message"] = _crash_message(report)
        elif report.skipped and row["outcome"] == "passed":
            row["outcome"] = "skipped"
        if report.when == "teardown":
            row["properties"] = [(n, v) for n, v in props if n != RIG_PROPERTY]

    def pytest_sessionfinish(self, session: pytest.Session) -> None:
        if self.worker:  # pytest-xdist: the controller writes the summary of all workers
            return
        from hil.testing.report import NO_MATPLOTLIB, write_summary

        notes = []
        try:
            import matplotlib  # noqa: F401
        except ImportError:
            notes.append(NO_MATPLOTLIB)
        self.root.mkdir(parents=True, exist_ok=True)
        write_summary(self.root / "index.html", list(self.rows.values()), notes)


def _crash_message(report: pytest.TestReport) -> str:
    crash = getattr(report.longrepr, "reprcrash", None)
    if crash is not None:
        return str(crash.message)
    return str(report.longreprtext).strip().splitlines()[-1:][0] if report.longreprtext else ""


def _factory_rigs(item: pytest.Item) -> list[Rig]:
    module = item.getparent(pytest.Module)
    return module.stash.get(_FACTORY_RIGS, []) if module is not None else []


@pytest.hookimpl(wrapper=True)
def pytest_runtest_call(item: pytest.Item) -> Iterator[None]:
    item.stash[_CHECKS_AT] = {id(r): len(r.checks) for r in _factory_rigs(item)}
    return (yield)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]
                              ) -> Iterator[None]:
    report = yield
    item.stash.setdefault(_PHASES, {})[report.when] = report
    if report.when == "call":
        _report_factory_rigs(item, report)
    return report


def _report_factory_rigs(item: pytest.Item, report: pytest.TestReport) -> None:
    """With ``--hil-report``: the files of each ``rig_factory`` rig this test asserted on (or
    made), with this test's own checks only, in the test's folder (``rig-N`` below it when
    there are several), their junit properties on the test's report."""
    root = item.config.getoption("hil_report", None)
    if not root:
        return
    at = item.stash.get(_CHECKS_AT, {})
    used = [(r, r.checks[at.get(id(r), 0):]) for r in _factory_rigs(item)]
    used = [(r, checks) for r, checks in used if checks or id(r) not in at]
    if not used:
        return
    from hil.testing.report import test_folder, write_test_report

    outcome = "passed" if report.passed else ("skipped" if report.skipped else "failed")
    message = _crash_message(report) if report.failed else ""
    folder = test_folder(Path(root).resolve(), item.nodeid)
    for n, (the_rig, checks) in enumerate(used):
        props = [(RIG_PROPERTY, the_rig.channel)]
        with contextlib.suppress(OSError):
            props += write_test_report(the_rig, folder / f"rig-{n}" if len(used) > 1
                                       else folder, item.nodeid, outcome, message, checks)
        report.user_properties.extend(props)
        item.user_properties.extend(props)


@pytest.fixture
def rig_config(request: pytest.FixtureRequest) -> RigConfig:
    """The test's rig configuration (module docstring)."""
    return _marked_config(request)


def _marked_config(request: pytest.FixtureRequest) -> RigConfig:
    """The command line's rig configuration with the ``@pytest.mark.hil`` keywords of
    ``request``'s node (a test: its module's, class's and its own; a module: the module's)
    on top, the nearest last."""
    opt = request.config.getoption
    base: dict[str, Any] = {}
    if opt("hil_interface", None):
        base["interface"] = opt("hil_interface")
    if opt("hil_channel", None):
        base["channel"] = opt("hil_channel")
    if opt("hil_realtime", False):
        base["mode"] = "realtime"
    if opt("hil_mode", None):
        base["mode"] = opt("hil_mode")
    marks = [m.kwargs for m in reversed(list(request.node.iter_markers("hil")))]
    for m in request.node.iter_markers("hil"):
        if m.args:
            raise pytest.UsageError(f"{request.node.nodeid}: @pytest.mark.hil takes keywords "
                                    f"only (scenario=..., params=...), got {m.args!r}")
    return config_from(RigConfig().with_(**base), marks)


@pytest.fixture
def rig(rig_config: RigConfig, request: pytest.FixtureRequest,
        tmp_path: Path) -> Iterator[Rig]:
    """A rig for this test (module docstring); closed after it, whatever happened."""
    the_rig = Rig(rig_config, folder=tmp_path / "rig")
    request.node.user_properties.append((RIG_PROPERTY, the_rig.channel))
    try:
        yield the_rig
    finally:
        try:
            _report(request, the_rig)
        finally:
            the_rig.close()


@pytest.fixture(scope="module")
def rig_factory(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
                ) -> Iterator[Callable[..., Rig]]:
    """Rigs that several tests of a module look at (one run per fault of a fault matrix,
    each test one expectation on it): ``rig_factory(**keywords)`` makes a rig of the
    command line's configuration, the module's ``@pytest.mark.hil`` and ``keywords`` on
    top (RigConfig's fields), in a folder and on a bus channel of its own; every rig it made
    is closed when the module's last test ends, however it ends. With ``--hil-report`` each
    test reports the rigs it asserted on, with its own checks."""
    base = _marked_config(request)
    made: list[Rig] = []
    request.node.stash[_FACTORY_RIGS] = made

    def make(**keywords: Any) -> Rig:
        the_rig = Rig(base.with_(**keywords),
                      folder=tmp_path_factory.mktemp("rig", numbered=True))
        made.append(the_rig)
        return the_rig

    try:
        yield make
    finally:
        for the_rig in reversed(made):
            with contextlib.suppress(Exception):  # the others are closed all the same
                the_rig.close()


def _report(request: pytest.FixtureRequest, the_rig: Rig) -> None:
    root = request.config.getoption("hil_report", None)
    if not root:
        return
    from hil.testing.report import test_folder, write_test_report

    phases = request.node.stash.get(_PHASES, {})
    call = phases.get("call")
    outcome = "passed" if call is None or call.passed else (
        "skipped" if call.skipped else "failed")
    message = _crash_message(call) if call is not None and call.failed else ""
    folder = test_folder(Path(root).resolve(), request.node.nodeid)
    with contextlib.suppress(OSError):
        props = write_test_report(the_rig, folder, request.node.nodeid, outcome, message)
        request.node.user_properties.extend(props)

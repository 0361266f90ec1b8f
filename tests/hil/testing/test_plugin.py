"""The swing-hil pytest plugin (hil/testing) run the way a user runs it: user test files
through ``pytester`` (pytest's own fixture for testing plugins), in-process where nothing
interrupts the run, in a child pytest where Ctrl-C is sent. The expectations are written here
from the fault policy (docs/faults.md: a dropped SWING_STATE is stale after 3 cycles, SAFE at
the next tick), not taken from a run."""

from __future__ import annotations

import json
import re
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from hil.can.udsbus import bus_root

#: a user's test file: one passing and two failing rig tests on 2.5 s of paper-flat
USER_TESTS = '''
import pytest

@pytest.mark.hil(duration_s=2.5)
def test_drop_goes_safe(rig):
    rig.inject("drop:SWING_STATE", at=2.0, duration=0.1)
    rig.expect_state("ACTIVE", throughout=(0.1, 1.99))
    rig.expect_state("SAFE", within_cycles=4, after=2.0)
    rig.expect_signal("e_w", abs_max=1e-3, between=(0.5, 2.0))
    rig.expect_no_reject()
    rig.expect_dtc("swing_state_stale", after=2.0)
    assert rig.status["state"] == 2  # the last CTRL_STATUS says SAFE

@pytest.mark.hil(duration_s=2.5)
def test_too_tight(rig):
    rig.payload_step(at=1.0, delta_1000kg=2.0)
    rig.expect_signal("e_w", abs_max=1e-6, between=(1.0, 2.5))

@pytest.mark.hil(duration_s=2.5)
def test_safe_too_soon(rig):
    rig.inject("drop:SWING_STATE@2+0.1")
    rig.expect_state("SAFE", within_cycles=1, after=2.0)
'''


def _channels(junit: Path) -> list[str]:
    """The bus channel of each rig test (the junit property ``hil_rig``)."""
    root = ET.parse(junit).getroot()
    return [p.get("value", "") for p in root.iter("property") if p.get("name") == "hil_rig"]


@pytest.fixture(scope="module")
def user_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[int, Path]:
    """USER_TESTS run once with -p swing_hil, a report folder and a junit file."""
    mp = pytest.MonkeyPatch()
    base = tmp_path_factory.mktemp("user")
    try:
        # a module-scoped run: pytester is function-scoped, so the plain pytest.main in a
        # folder of its own (the same in-process run pytester's runpytest_inprocess does)
        (base / "test_user.py").write_text(USER_TESTS)
        mp.chdir(base)
        junit = base / "junit.xml"
        code = pytest.main(["-p", "swing_hil", "-p", "no:cacheprovider", "-q",
                            "--hil-report", str(base / "report"), f"--junitxml={junit}",
                            "-p", "no:xdist", "-p", "no:randomly", str(base / "test_user.py")])
    finally:
        mp.undo()
        # what the run imported from its folder leaves with it (pytester's in-process runs
        # do the same): a later in-process run of another test_user.py imports its own
        for name, mod in list(sys.modules.items()):
            if str(getattr(mod, "__file__", "") or "").startswith(str(base)):
                del sys.modules[name]
    return code, base


def test_inert_unless_asked_for(pytester: pytest.Pytester) -> None:
    """Installed but not enabled: the options only; no rig plugin, fixture or marker."""
    pytester.makepyfile(
        """
        def test_no_rig(request):
            assert request.config.pluginmanager.has_plugin("swing_hil")  # the entry point
            assert not request.config.pluginmanager.has_plugin("swing_hil.rig")
            assert "rig" not in request.fixturenames
            assert not any(m.startswith("hil(") for m in request.config.getini("markers"))
        def test_uses_rig(rig):
            pass
        """)
    result = pytester.runpytest_inprocess("-p", "no:cacheprovider", "-p", "no:xdist")
    result.assert_outcomes(passed=1, errors=1)
    result.stdout.fnmatch_lines(["*fixture 'rig' not found*"])
    assert "--hil-report" in pytester.runpytest_inprocess("--help").stdout.str()


def test_enabled_by_the_ini_option(pytester: pytest.Pytester) -> None:
    pytester.makeini("[pytest]\nswing_hil = true\n")
    pytester.makepyfile(
        """
        import pytest
        @pytest.mark.hil(scenario="paper-slope", params="arc-paper", sensors="machine",
                         duration_s=1.5, seed=3)
        def test_config(rig, rig_config):
            assert rig.config is rig_config
            assert (rig_config.scenario, rig_config.params, rig_config.sensors) == (
                "paper-slope", "arc-paper", "machine")
            assert rig.scenario.duration_s == 1.5 and rig.scenario.sensors.sigma_omega > 0
        def test_default(rig):
            assert rig.config.mode == "lockstep" and rig.config.interface == "swinghil"
        @pytest.mark.hil(scenairo="paper-flat")
        def test_misspelt(rig):
            pass
        """)
    result = pytester.runpytest_inprocess("-p", "no:cacheprovider", "-p", "no:xdist")
    result.assert_outcomes(passed=2, errors=1)
    result.stdout.fnmatch_lines(["*rig option 'scenairo'*did you mean 'scenario'*"])


def test_passing_and_failing_user_tests(user_run: tuple[int, Path]) -> None:
    code, base = user_run
    assert code == pytest.ExitCode.TESTS_FAILED
    root = ET.parse(base / "junit.xml").getroot()
    cases = {c.get("name"): c for c in root.iter("testcase")}
    assert set(cases) == {"test_drop_goes_safe", "test_too_tight", "test_safe_too_soon"}
    assert cases["test_drop_goes_safe"].find("failure") is None
    tight = cases["test_too_tight"].find("failure")
    assert tight is not None
    msg = tight.get("message", "")
    # the time and the value where it failed, the bound, the window, the worst sample
    assert re.search(r"\|e_w\| = [0-9.e-]+ at t = 1\.\d{3} s exceeds 1e-06", msg), msg
    assert "in [1, 2.5] s" in msg and "the worst" in msg
    soon = cases["test_safe_too_soon"].find("failure")
    assert soon is not None
    msg = soon.get("message", "")
    # SAFE 3 cycles after the drop (stale after 3 cycles): 15 ms > 1 cycle, with the reason
    assert "first SAFE at t = 2.015 s (reason: SWING_STATE stale)" in msg, msg
    assert "3 cycles (15.0 ms) after 2 s > 1 cycles (5.0 ms); ACTIVE until then" in msg, msg


def test_each_test_on_its_own_channel_left_behind_nowhere(user_run: tuple[int, Path]) -> None:
    _code, base = user_run
    channels = _channels(base / "junit.xml")
    assert len(channels) == 3 and len(set(channels)) == 3
    for ch in channels:
        assert not (bus_root() / ch).exists(), ch


def test_report_files_and_junit_properties(user_run: tuple[int, Path]) -> None:
    _code, base = user_run
    report = base / "report"
    root = ET.parse(base / "junit.xml").getroot()
    for case in root.iter("testcase"):
        props = {p.get("name"): p.get("value") for p in case.iter("property")}
        for key in ("hil_figure", "hil_metrics", "hil_can_log"):
            path = Path(props[key])
            assert path.is_file() and path.is_relative_to(report.resolve()), (key, path)
        assert Path(props["hil_figure"]).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        metrics = json.loads(Path(props["hil_metrics"]).read_text())
        assert metrics["outcome"] == ("passed" if case.get("name") == "test_drop_goes_safe"
                                      else "failed")
        failed = [c for c in metrics["checks"] if c["failed_at"] is not None]
        assert bool(failed) == (metrics["outcome"] == "failed")
        # the CAN log, read back by python-can: the controller's CTRL_STATUS in it
        import can

        from hil.can.codec import Codec

        ids = {m.arbitration_id for m in can.ASCReader(props["hil_can_log"])}
        assert {Codec().frame_id(n) for n in ("CTRL_STATUS", "VALVE_CMD", "SWING_STATE")} <= ids
    html = (report / "index.html").read_text()
    assert html.count("<tr style=") == 3 and "1 passed" in html and "2 failed" in html
    assert "test_too_tight" in html and "exceeds 1e-06" in html


#: a user's test interrupted by Ctrl-C while its rig runs: a thread waits for the run to be
#: under way (``ready(rig)``), writes this process's children and the rig's channel to
#: ``interrupt.json`` and sends SIGINT to the process (what Ctrl-C in a terminal does)
INTERRUPTED_TEST = '''
import json, os, signal, threading, time
from pathlib import Path

import pytest

from hil.can.udsbus import bus_root


def children():
    out = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                if int((p / "stat").read_text().rsplit(")", 1)[1].split()[1]) == os.getpid():
                    out.append(int(p.name))
            except (OSError, ValueError, IndexError):
                pass
    return out


def interrupt_when(ready, rig):
    def run():
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not ready(rig):
            time.sleep(0.02)
        time.sleep(0.3)  # well inside the run
        Path("interrupt.json").write_text(json.dumps(
            {"children": children(), "channel": rig.channel,
             "folder_existed": (bus_root() / rig.channel).exists()}))
        os.kill(os.getpid(), signal.SIGINT)
    threading.Thread(target=run, daemon=True).start()


@pytest.mark.hil(mode=MODE)
def test_interrupted(rig):
    interrupt_when(READY, rig)
    rig.run()
    raise AssertionError("the run ended before the interrupt")
'''


#: the interrupted session's last word: every child process of the pytest process still
#: there when pytest ends (after the rig's teardown, before the process exits and its
#: children go to init, which would reap a zombie and hide it), with its state (Z: a zombie)
CHILDREN_AT_EXIT = '''
import json, os
from pathlib import Path


def pytest_unconfigure(config):
    left = {}
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                stat = (p / "stat").read_text().rsplit(")", 1)[1].split()
            except (OSError, IndexError):
                continue
            if int(stat[1]) == os.getpid():
                left[p.name] = stat[0]
    Path("at_exit.json").write_text(json.dumps(left))
'''


def _interrupted(pytester: pytest.Pytester, mode: str, ready: str) -> dict:
    pytester.makepyfile(INTERRUPTED_TEST.replace("MODE", repr(mode)).replace("READY", ready))
    pytester.makeconftest(CHILDREN_AT_EXIT)
    result = pytester.runpytest_subprocess("-p", "swing_hil", "-p", "no:cacheprovider",
                                           "-p", "no:xdist", timeout=300)
    assert result.ret == pytest.ExitCode.INTERRUPTED, result.stdout.str()[-2000:]
    result.stdout.fnmatch_lines(["*KeyboardInterrupt*"])
    seen = json.loads((pytester.path / "interrupt.json").read_text())
    seen["at_exit"] = json.loads((pytester.path / "at_exit.json").read_text())
    return seen


def _gone(pid: int) -> bool:
    """The process ended (no such pid, or a zombie nobody has reaped yet)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return True
    return state in ("Z", "X")


def test_ctrl_c_in_a_lockstep_run_leaves_no_bus_folder(pytester: pytest.Pytester) -> None:
    seen = _interrupted(pytester, "lockstep",
                        "lambda rig: (bus_root() / rig.channel).exists()")
    assert seen["folder_existed"], "interrupted before the run was under way"
    assert not (bus_root() / seen["channel"]).exists()
    assert all(_gone(pid) for pid in seen["children"])
    assert seen["at_exit"] == {}, seen["at_exit"]  # pid -> state: a zombie (Z) counts


@pytest.mark.slow
def test_ctrl_c_in_a_realtime_run_leaves_no_process(pytester: pytest.Pytester) -> None:
    """Real time: the plant emulator is a child process; after Ctrl-C it is gone (by pid)."""
    seen = _interrupted(pytester, "realtime", "lambda rig: bool(children())")
    assert seen["children"], "no plant process was seen"
    deadline = time.monotonic() + 10.0  # SIGKILL'd by the run's teardown: gone at once
    while not all(_gone(pid) for pid in seen["children"]) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert [pid for pid in seen["children"] if not _gone(pid)] == []
    assert not (bus_root() / seen["channel"]).exists()
    # reaped by the teardown, not left a zombie until the session's process exits
    assert seen["at_exit"] == {}, seen["at_exit"]  # pid -> state: a zombie (Z) counts


EXAMPLE = Path(__file__).resolve().parents[3] / "examples" / "test_swing_hil_example.py"


def test_the_shipped_example_passes(pytester: pytest.Pytester) -> None:
    """examples/test_swing_hil_example.py (docs/testing.md's file) runs green as a user runs
    it: its own folder, the plugin asked for with -p swing_hil."""
    pytester.makepyfile(**{EXAMPLE.stem: EXAMPLE.read_text()})
    result = pytester.runpytest_inprocess("-p", "swing_hil", "-p", "no:cacheprovider",
                                          "-p", "no:xdist")
    result.assert_outcomes(passed=3)


def test_the_entry_point_imports_nothing_and_the_gateway_not_the_plugin() -> None:
    """pytest loads the entry point in every session: it must cost nothing (only pytest);
    the gateway's ``hil controller`` never loads the test plugin."""
    import subprocess
    import sys

    code = ("import sys\nimport hil.testing.entry\n"
            "print(sorted(m for m in sys.modules if m.startswith(('hil.', 'numpy', 'can'))))\n"
            "import hil.commands.controller\n"
            "print(sorted(m for m in sys.modules if m.startswith('hil.testing')))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.splitlines()
    assert out[0] == "['hil.testing', 'hil.testing.entry']", out[0]
    assert out[1] == "['hil.testing', 'hil.testing.entry']", out[1]


def test_reports_without_matplotlib_say_so(pytester: pytest.Pytester,
                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """A core install has no matplotlib: the test still runs and reports, without a
    figure, and the junit property and the summary say why."""
    import sys

    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib: ImportError
    pytester.makepyfile(
        """
        import pytest
        @pytest.mark.hil(duration_s=0.5)
        def test_short(rig):
            rig.expect_signal("omega", max=1.0)
        """)
    result = pytester.runpytest_inprocess("-p", "swing_hil", "-p", "no:cacheprovider",
                                          "-p", "no:xdist", "--hil-report", "rep",
                                          "--junitxml=j.xml")
    result.assert_outcomes(passed=1)
    props = [(p.get("name"), p.get("value"))
             for p in ET.parse(pytester.path / "j.xml").getroot().iter("property")]
    assert ("hil_note", "matplotlib is not installed: no figures (pip install "
            "'swing-hil[lab]')") in props
    assert "hil_figure" not in {n for n, _ in props}
    assert not list((pytester.path / "rep").rglob("*.png"))
    assert list((pytester.path / "rep").rglob("can.asc"))
    assert "matplotlib is not installed" in (pytester.path / "rep" / "index.html").read_text()


def test_a_shared_factory_rig_is_reported_by_each_test_with_its_own_checks(
        pytester: pytest.Pytester) -> None:
    """``rig_factory``: one run two tests look at; with ``--hil-report`` each test's folder
    holds that run's files with the checks of that test only, the failure marked in the
    failing one's, and the junit properties and the HTML summary name both tests."""
    pytester.makepyfile(
        """
        import pytest

        pytestmark = pytest.mark.hil(duration_s=2.5)

        @pytest.fixture(scope="module")
        def shared(rig_factory):
            r = rig_factory()
            r.inject("drop:SWING_STATE", at=2.0, duration=0.1)
            r.run()
            return r

        def test_goes_safe(shared):
            shared.expect_state("SAFE", within_cycles=4, after=2.0)

        def test_too_tight(shared):
            shared.expect_signal("e_w", abs_max=1e-9, between=(1.0, 2.0))
        """)
    result = pytester.runpytest_inprocess("-p", "swing_hil", "-p", "no:cacheprovider",
                                          "-p", "no:xdist", "--hil-report", "rep",
                                          "--junitxml=j.xml")
    result.assert_outcomes(passed=1, failed=1)
    rep = pytester.path / "rep"
    by_test = {json.loads(m.read_text())["test"].split("::")[-1]: json.loads(m.read_text())
               for m in rep.rglob("metrics.json")}
    assert set(by_test) == {"test_goes_safe", "test_too_tight"}
    assert [c["kind"] for c in by_test["test_goes_safe"]["checks"]] == ["state"]
    assert [c["kind"] for c in by_test["test_too_tight"]["checks"]] == ["signal"]
    assert by_test["test_goes_safe"]["outcome"] == "passed"
    tight = by_test["test_too_tight"]
    assert tight["outcome"] == "failed" and "e_w" in tight["message"]
    assert tight["checks"][0]["failed_at"] is not None
    assert len(list(rep.rglob("signals.png"))) == 2 and len(list(rep.rglob("can.asc"))) == 2
    cases = {c.get("name"): {p.get("name") for p in c.iter("property")}
             for c in ET.parse(pytester.path / "j.xml").getroot().iter("testcase")}
    assert all({"hil_metrics", "hil_can_log", "hil_figure"} <= names
               for names in cases.values()), cases
    index = (rep / "index.html").read_text()
    assert "test_goes_safe" in index and "test_too_tight" in index

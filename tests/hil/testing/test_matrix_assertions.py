"""The plugin's assertions our fault matrix and replay regression are written with
(tests/hil/regression/), run as a user runs them (``pytester``): their messages when they
fail, and the regression suites failing when the controller is broken on purpose (a later
stale limit, other gains), not only passing. The expectations are written here from the
fault policy (docs/faults.md: a dropped SWING_STATE is stale after 3 cycles, SAFE at the next
tick; the lever back at neutral only at 5 s), not taken from a run."""

from __future__ import annotations

from pathlib import Path

import pytest

REGRESSION = Path(__file__).resolve().parents[1] / "regression"

#: user tests, each failing one new assertion, on 2.5 s of paper-flat (the lever never back
#: at neutral: a SAFE episode cannot recover) and the in-process bus
USER_TESTS = '''
import pytest

pytestmark = pytest.mark.hil(duration_s=2.5, interface="memory")

def drop(rig):
    rig.inject("drop:SWING_STATE", at=2.0, duration=0.1)

def test_never_back(rig):
    drop(rig)
    rig.expect_state("SAFE", after=2.0, within_cycles=3, then="ACTIVE")

def test_wrong_reason(rig):
    drop(rig)
    rig.expect_state("SAFE", after=2.0, within_cycles=3, reason="LINK_ANGLES")

def test_a_dtc_where_none_may_be(rig):
    drop(rig)
    rig.expect_no_dtc(after=2.0)

def test_a_slow_reaction(rig):
    drop(rig)
    rig.expect_reaction(after=2.0, within_ms=10.0)

def test_no_reaction(rig):
    rig.expect_reaction(after=1.0)

def test_what_holds(rig):
    drop(rig)
    t = rig.expect_state("SAFE", after=2.0, within_cycles=3, reason="SWING_STATE")
    assert t == pytest.approx(2.015)
    assert rig.expect_reaction(after=2.0, within_ms=20.0) == pytest.approx(0.020)
    r = rig.reaction_time(after=2.0)
    assert r["inputs"] == ("SWING_STATE",) and r["last_fresh_s"] == pytest.approx(1.995)
    rig.expect_no_dtc("crc_reject", "operator_cmd_stale", after=2.0)
'''


def _failures(result: pytest.RunResult) -> dict[str, str]:
    """test name -> its failure's message (the report's longrepr text)."""
    out = {}
    for rep in result.reprec.getreports("pytest_runtest_logreport"):  # type: ignore[attr-defined]
        if rep.when == "call" and rep.failed:
            out[rep.nodeid.split("::")[-1]] = str(rep.longrepr)
    return out


def test_the_new_assertions_say_where_they_failed(pytester: pytest.Pytester) -> None:
    pytester.makepyfile(test_matrix_user=USER_TESTS)
    result = pytester.runpytest_inprocess("-p", "swing_hil", "-p", "no:cacheprovider",
                                          "-p", "no:xdist")
    result.assert_outcomes(passed=1, failed=5)
    msg = _failures(result)
    assert ("expect_state('SAFE', after=2.0, within_cycles=3, then='ACTIVE'): SAFE at "
            "t = 2.015 s, never ACTIVE again to the end of the run (t = 2.500 s: SAFE "
            "(reason: SWING_STATE stale))") in msg["test_never_back"], msg["test_never_back"]
    assert ("SAFE at t = 2.015 s, but the service's change to SAFE gave the reason "
            "'SWING_STATE stale', which does not name 'LINK_ANGLES'") in msg["test_wrong_reason"]
    assert ("expect_no_dtc(after=2.0): 1 DTC(s) active at or after 2 s: swing_state_stale "
            "(SPN 520192 FMI 9, UDS 0xFE0009) active 2.015 to") in msg[
                "test_a_dtc_where_none_may_be"], msg["test_a_dtc_where_none_may_be"]
    assert ("expect_reaction(after=2.0, within_ms=10.0): 20.0 ms from the last fresh frame "
            "(t = 1.995 s; flagged: SWING_STATE) to the first neutral VALVE_CMD or "
            "non-ACTIVE tick (t = 2.015 s) > 10.0 ms, within_ms") in msg["test_a_slow_reaction"]
    assert ("expect_reaction(after=1.0): no reaction: the service commanded at every tick "
            "from 1 s to the end (2.500 s)") in msg["test_no_reaction"], msg["test_no_reaction"]


def _regression_copy(pytester: pytest.Pytester, module: str, patch: str) -> None:
    """tests/hil/regression's ``module`` and conftest in pytester's folder, the conftest
    with ``patch`` added (the break)."""
    conftest = (REGRESSION / "conftest.py").read_text()
    pytester.makeconftest(conftest + "\n\n" + patch)
    pytester.makepyfile(**{module: (REGRESSION / f"{module}.py").read_text()})


def test_a_later_stale_limit_fails_the_fault_matrix(pytester: pytest.Pytester) -> None:
    """The fault matrix's row of a dropped SWING_STATE with the stale limit at 6 cycles
    instead of the policy's 3: SAFE 30 ms after the drop instead of 15, the reaction 35 ms
    instead of 20: both tests fail and say so; the DTC is still reported (it passes)."""
    _regression_copy(pytester, "test_fault_matrix", '''
import functools
import importlib

import pytest


@pytest.fixture(autouse=True)
def later_stale_limit(monkeypatch):
    # the module the rig imports now (sys.modules'): an in-process pytester run may have
    # imported it anew, the package's attribute may still be an older copy
    cosim = importlib.import_module("hil.harness.cosim")
    monkeypatch.setattr(cosim, "ServiceConfig",
                        functools.partial(cosim.ServiceConfig, stale_cycles=6.0))
''')
    result = pytester.runpytest_inprocess("-p", "no:cacheprovider", "-p", "no:xdist",
                                          "-k", "drop and SWING_STATE and not same")
    result.assert_outcomes(passed=1, failed=2)
    msg = _failures(result)
    state = msg["test_safe_row_goes_safe_and_recovers[drop SWING_STATE 100 ms]"]
    assert "first SAFE at t = 2.030 s (reason: SWING_STATE stale), 6 cycles (30.0 ms) after " \
           "2 s > 3 cycles (15.0 ms); ACTIVE until then" in state, state
    reaction = msg["test_safe_row_reaction_time[drop SWING_STATE 100 ms]"]
    assert "35.0 ms from the last fresh frame (t = 1.995 s; flagged: SWING_STATE)" in reaction
    assert "> 20.0 ms, within_ms" in reaction, reaction


def test_other_gains_fail_the_replay_regression(pytester: pytest.Pytester) -> None:
    """The reference run with the ARC's velocity gain k_w at 40 instead of ARC-N's: the
    commands differ from the reference log, the test fails naming the first tick, both
    currents and what to do about a deliberate change."""
    kw = pytester.path / "kw40.toml"
    kw.write_text('base = "arc-n"\n[arc]\nk_w = 40.0\n')
    _regression_copy(pytester, "test_replay_reference", f'''
import pytest


@pytest.fixture
def rig_config(rig_config):
    return rig_config.with_(params={str(kw)!r})
''')
    result = pytester.runpytest_inprocess("-p", "no:cacheprovider", "-p", "no:xdist")
    result.assert_outcomes(passed=1, failed=1)
    msg = _failures(result)["test_the_reference_run_commands_what_the_reference_log_recorded"]
    assert "expect_commands_match(" in msg and "paper-flat-ref.blf" in msg, msg
    assert "VALVE_CMD i_" in msg and " differs first at tick " in msg, msg
    assert "reference " in msg and " mA, rig " in msg and "> 0.02 mA" in msg, msg
    assert "record the reference again (hil replay --update-ref)" in msg, msg


def test_the_memory_bus_is_lockstep_only() -> None:
    from hil.testing.rig import RigConfig, RigError

    with pytest.raises(RigError, match=r"'memory' is the co-simulation's bus.*lockstep"):
        RigConfig(interface="memory", mode="realtime")

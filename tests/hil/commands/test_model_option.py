"""``--model FILE`` (the controller's nominal model, controller/nominal.py) on ``hil
simulate``, ``hil compare``, ``hil controller`` and ``hil demo``, and ``controller.model`` in
the gateway configuration: the controller runs on the file's model while the plant keeps the
scenario's machine; which model ran is in metrics.json, the summary and the status; a bad file
is one line."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

import hil.commands.controller as controller_command
from controller.model import MACHINE_FILE
from controller.params import load_controller_params
from hil.cli import main
from hil.deploy.gateway import GatewayConfigError, check_gateway_config, load_gateway_config
from hil.sim.batch import run_batch
from plant_emulator.machine import MACHINE_FILE as PLANT_MACHINE
from plant_emulator.scenario import load_scenario
from tests.controller.test_nominal import scaled_inertia_file, with_values
from tests.hil.commands.test_demo_cli import short_scenario

INERTIA_ERROR = 1.2  #: the wrong model: every inertia coefficient 20 % high
SECONDS = 1.5  #: the runs' scenario length [s] (the swing command starts at 0.5 s)


def _metrics(out: Path) -> dict:
    return json.loads((out / "metrics.json").read_text())


def test_simulate_runs_the_controller_on_the_model(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture) -> None:
    """The plant is Table 2's machine in every run: the model 20 % off on inertia tracks
    differently; the true machine as the model file gives the default run to the bit."""
    sc = short_scenario(tmp_path, SECONDS)
    heavy = scaled_inertia_file(tmp_path / "heavy.toml", INERTIA_ERROR)
    true = tmp_path / "true.toml"
    true.write_text(PLANT_MACHINE.read_text())  # the emulated machine's own file
    # the default run: what hil simulate runs without --model (its own tests say so)
    default = run_batch(load_scenario(sc), "arc", load_controller_params(),
                        timeseries=tmp_path / "default.csv")
    ts0 = (tmp_path / "default.csv").read_text()
    runs = {}
    for name, model in (("heavy", heavy), ("true", true)):
        out = tmp_path / name
        assert main(["simulate", "--scenario", str(sc), "--out", str(out),
                     "--model", str(model)]) == 0
        runs[name] = (_metrics(out), (out / "timeseries.csv").read_text(),
                      capsys.readouterr().out)
    (off, ts1, out1), (same, ts2, out2) = runs["heavy"], runs["true"]
    assert ts2 == ts0 and same["rms_e_w"] == default.metrics["rms_e_w"]
    assert ts1 != ts0 and off["rms_e_w"] != default.metrics["rms_e_w"]
    assert default.metrics["model"]["default"]
    assert default.metrics["model"]["file"] == str(MACHINE_FILE)
    assert off["model"]["file"] == str(heavy) and not off["model"]["default"]
    assert len(off["model"]["sha256"]) == 64
    assert f"model heavy.toml sha256 {off['model']['sha256'][:12]}" in out1
    assert "model true.toml sha256" in out2


def test_compare_takes_one_model_for_every_row(tmp_path: Path,
                                               capsys: pytest.CaptureFixture) -> None:
    sc = short_scenario(tmp_path, 0.5)
    heavy = scaled_inertia_file(tmp_path / "heavy.toml", INERTIA_ERROR)
    out = tmp_path / "c"
    assert main(["compare", "--scenario", str(sc), "--params", "arc-n", "--params",
                 "arc-paper", "--controller", "arc", "--model", str(heavy),
                 "--out", str(out)]) == 0
    rows = json.loads((out / "comparison.json").read_text())
    assert len(rows) == 2 and all(r["model"]["file"] == str(heavy) for r in rows)
    assert [r["label"] for r in rows] == ["ARC-N (arc-n)", "ARC (arc-paper)"]  # one model
    assert "controller model heavy.toml sha256" in (out / "comparison.md").read_text()
    assert "controller model heavy.toml" in capsys.readouterr().out


def test_compare_takes_several_models_each_row_labelled_by_its_model(
        tmp_path: Path) -> None:
    sc = short_scenario(tmp_path, 1.0)
    heavy = scaled_inertia_file(tmp_path / "heavy.toml", INERTIA_ERROR)
    out = tmp_path / "c"
    assert main(["compare", "--scenario", str(sc), "--params", "arc-n", "--controller", "arc",
                 "--model", str(MACHINE_FILE), "--model", str(heavy),
                 "--out", str(out)]) == 0
    rows = json.loads((out / "comparison.json").read_text())
    assert [(r["label"], r["folder"], r["model"]["file"]) for r in rows] == [
        ("ARC-N (arc-n, machine_table2)", "machine_table2/arc-n/arc-n", str(MACHINE_FILE)),
        ("ARC-N (arc-n, heavy)", "heavy/arc-n/arc-n", str(heavy))]
    assert rows[0]["rms_e_w"] != rows[1]["rms_e_w"]
    md = (out / "comparison.md").read_text()
    assert "| short-flat | ARC-N (arc-n, heavy) |" in md
    assert "controller model machine_table2.toml sha256" in md and "; model heavy.toml" in md


@pytest.mark.parametrize("command", ["simulate", "compare", "demo", "controller"])
def test_a_bad_model_file_is_one_line_before_anything_runs(
        command: str, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    bad = with_values(tmp_path / "machine.toml", b_c_kNm_per_rad_s="-3.0")
    args = {"simulate": ["simulate"], "compare": ["compare"],
            "demo": ["demo", "--lockstep", "--no-telemetry", "--quiet"],
            "controller": ["controller", "--interface", "virtual", "--channel",
                           f"model-bad-{os.getpid()}", "--no-telemetry", "--duration", "1"]}
    out = tmp_path / "out"
    rc = main([*args[command], "--model", str(bad),
               *(["--out", str(out)] if command != "controller" else [])])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "Traceback" not in err, err
    assert err.count("\n") == 0 and str(bad) in err and "motion.b_c_kNm_per_rad_s" in err, err
    assert not (out / "metrics.json").exists()


def _built(monkeypatch: pytest.MonkeyPatch) -> list:
    """The services ``hil controller`` builds, kept for the test to look at."""
    built: list = []
    real = controller_command.build_service

    def keep(*args, **kwargs):
        built.append(real(*args, **kwargs))
        return built[-1]

    monkeypatch.setattr(controller_command, "build_service", keep)
    return built


def test_controller_runs_on_the_model_of_the_command_line_or_the_configuration(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """In-process: the built service's controller has the model's inertia polynomials and
    its parameter set the model's friction; ``controller.model`` of a configuration (relative
    to the file) does the same, and the command line wins over it."""
    heavy = scaled_inertia_file(tmp_path / "heavy.toml", INERTIA_ERROR)
    slick = with_values(tmp_path / "slick.toml", b_c_kNm_per_rad_s="20.0")
    cfg = tmp_path / "service.toml"
    cfg.write_text('[controller]\nmodel = "slick.toml"\n[zenoh]\nenabled = false\n'
                   '[can]\ninterface = "virtual"\n')
    built = _built(monkeypatch)
    common = ["--lockstep", "--idle-timeout", "0.2", "--duration", "5", "--no-telemetry",
              "--no-uds"]
    for extra in (["--model", str(heavy)], ["--config", str(cfg)],
                  ["--config", str(cfg), "--model", str(heavy)]):
        assert main(["controller", "--interface", "virtual", "--channel",
                     f"model-{os.getpid()}-{len(built)}", *common, *extra]) == 0
    by_cli, by_cfg, both = built
    assert by_cli.setup.model.path == heavy and by_cfg.setup.model.path == slick
    assert both.setup.model.path == heavy
    assert by_cli.service.controller.inertia._est._machine is by_cli.setup.model.machine
    assert by_cfg.params.observer_b_c == 20.0 and by_cli.params.observer_b_c == 28.4


def test_the_gateway_key_is_checked_and_shown(tmp_path: Path,
                                              capsys: pytest.CaptureFixture) -> None:
    good = scaled_inertia_file(tmp_path / "machine.toml", INERTIA_ERROR)
    gw = tmp_path / "gateway.toml"
    gw.write_text('[can]\ninterface = "virtual"\n[controller]\nmodel = "machine.toml"\n')
    cfg = load_gateway_config(gw)
    assert cfg.model == good and cfg.nominal_model().path == good
    check_gateway_config(cfg)
    assert main(["config", "check", str(gw)]) == 0
    printed = capsys.readouterr().out
    assert f'model = "{good}"' in printed and cfg.nominal_model().sha256 in printed
    # the default: Table 2
    gw.write_text('[can]\ninterface = "virtual"\n[controller]\nmodel = ""\n')
    assert load_gateway_config(gw).nominal_model().default
    # a bad model file: one line naming the configuration, the key, the file and its key
    with_values(good, F_c_kNm="inf")
    gw.write_text('[can]\ninterface = "virtual"\n[controller]\nmodel = "machine.toml"\n')
    with pytest.raises(GatewayConfigError) as info:
        check_gateway_config(load_gateway_config(gw))
    msg = str(info.value)
    assert "\n" not in msg and str(gw) in msg and "controller.model" in msg, msg
    assert str(good) in msg and "motion.F_c_kNm" in msg, msg
    assert main(["config", "check", str(gw)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "controller.model" in err and "F_c_kNm" in err, err
    gw.write_text('[controller]\nmodel = "nowhere.toml"\n')
    with pytest.raises(GatewayConfigError, match=r"controller\.model.*no such machine file"):
        check_gateway_config(load_gateway_config(gw))


def test_the_status_says_which_model_the_service_runs(tmp_path: Path) -> None:
    """The status document (the telemetry's queryable) names the model beside the set."""
    from controller.nominal import load_nominal_model
    from hil.app import ServiceSetup, TelemetrySetup, build_service
    from hil.can.bus import open_bus

    heavy = scaled_inertia_file(tmp_path / "heavy.toml", INERTIA_ERROR)
    shown = {}
    for name, model in (("heavy", load_nominal_model(heavy)), ("default", None)):
        running = build_service(
            ServiceSetup(load_controller_params(), lockstep=True, model=model,
                         telemetry=TelemetrySetup(enabled=False)),
            open_bus("virtual", f"model-status-{os.getpid()}-{name}"))
        try:
            assert running.telemetry is not None
            shown[name] = running.telemetry.status()["config"]["model"]
        finally:
            running.close()
    assert shown["heavy"]["file"] == str(heavy) and not shown["heavy"]["default"]
    assert shown["heavy"]["label"].startswith("heavy.toml sha256 ")
    assert shown["default"]["default"] and shown["default"]["file"] == str(MACHINE_FILE)


@pytest.mark.parametrize("faults", [(), ("--fault", "drop:SWING_STATE@0.5+0.02")],
                         ids=["lockstep", "co-simulation with a fault"])
def test_demo_runs_the_service_on_the_model(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                            capsys: pytest.CaptureFixture,
                                            faults: tuple[str, ...]) -> None:
    """A lockstep demo (with a fault: the co-simulation): the service it builds runs on the
    model (in-process), the plant on the scenario's machine; metrics.json and the first line
    say which model ran."""
    import hil.harness.cosim as cosim
    import hil.harness.demo as demo_harness

    built: list = []
    for module in (demo_harness, cosim):
        def keep(*args, real=module.build_service, **kwargs):
            built.append(real(*args, **kwargs))
            return built[-1]

        monkeypatch.setattr(module, "build_service", keep)
    heavy = scaled_inertia_file(tmp_path / "heavy.toml", INERTIA_ERROR)
    out = tmp_path / "demo"
    assert main(["demo", "--lockstep", "--no-telemetry", "--quiet", "--scenario",
                 str(short_scenario(tmp_path, 1.0)), "--model", str(heavy),
                 "--out", str(out), *faults]) == 0
    (running,) = built
    assert running.setup.model.path == heavy
    assert running.service.controller.inertia._est._machine is running.setup.model.machine
    doc = _metrics(out)
    assert doc["model"]["file"] == str(heavy) and doc["complete"]
    assert "model heavy.toml sha256" in capsys.readouterr().err


def test_xcp_freeze_of_a_service_on_a_model_keeps_the_set(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The slave of a service on a model shows the model's nominal values (read-only); a
    frozen file takes the calibrated gains from the page and the rest from the set, so the
    model is not baked into the set (and applied twice when it runs with --model again)."""
    import dataclasses

    import hil.xcp.client as xcp_client
    from controller.nominal import apply_model, load_nominal_model
    from hil.app import ServiceSetup, build_service
    from hil.can.bus import open_bus
    from hil.xcp.config import XcpConfig
    from hil.xcp.memory import CalPage
    from hil.xcp.sidecar import xcp_sidecar

    stiff = load_nominal_model(with_values(tmp_path / "stiff.toml", beta_e_bar="3000.0",
                                           b_c_kNm_per_rad_s="20.0"))
    params = load_controller_params()
    running = build_service(
        ServiceSetup(params, lockstep=True, model=stiff,
                     sidecars=(xcp_sidecar(XcpConfig(), "arc"),)),
        open_bus("virtual", f"model-xcp-{os.getpid()}"))
    try:
        page = running.sidecars[0].working
        assert page.params == apply_model(params, stiff) != params  # what the slave shows
        calibrated = CalPage(dataclasses.replace(page.params, k_w=95.0), page.objects).image
    finally:
        running.close()

    class Slave:  # the running slave's answers (hil/xcp/client.py's own tests cover the wire)
        def __init__(self, *_args: object) -> None:
            pass

        def connect(self) -> None:
            pass

        def upload(self, address: int, size: int) -> bytes:
            return calibrated[:size]

        def disconnect(self) -> None:
            pass

    monkeypatch.setattr(xcp_client, "XcpClient", Slave)
    out = tmp_path / "tuned.toml"
    assert main(["xcp", "freeze", "--interface", "virtual", "--channel",
                 f"model-xcp-freeze-{os.getpid()}", "--out", str(out)]) == 0
    frozen = load_controller_params(out)
    assert frozen.k_w == 95.0
    assert (frozen.beta_e_hat, frozen.observer_b_c) == (params.beta_e_hat, params.observer_b_c)

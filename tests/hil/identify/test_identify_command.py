"""hil identify on logs: the one-line refusals (another DBC, too short, saturated) and a
lockstep log of the identify-excitation scenario recorded through the bus path on a machine
that differs from Table 2 by known factors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import can
import numpy as np
import pytest

from dbc import DEFAULT_DBC
from hil.can.dbc import load_cantools

DT = 0.005


def _write_log(path: Path, seconds: float, i_a_mA: float, ids_shift: int = 0) -> Path:
    """A log of the swing drive's frames on a 5 ms grid (the controller's view), the valve
    commanded ``i_a_mA``; ``ids_shift`` moves every identifier (a bus of another DBC)."""
    db = load_cantools(DEFAULT_DBC)
    values = {
        "SWING_STATE": {"omega": 0.1, "theta": 0.0},
        "MOTOR_PRESSURES": {"p1": 60.0, "p2": 30.0, "Ps": 255.0},
        "LINK_ANGLES": {"q1": 0.5, "q2": 1.5, "q3": 1.0},
        "VALVE_CMD": {"i_a": i_a_mA, "i_b": 0.0, "enable": 1},
    }
    writer = can.Logger(str(path))
    for k in range(int(seconds / DT)):
        for name, v in values.items():
            m = db.get_message_by_name(name)
            data = m.encode({**v, "Counter": k % 16, "CRC": 0}, strict=False)
            writer.on_message_received(can.Message(
                timestamp=1000.0 + k * DT, arbitration_id=m.frame_id + ids_shift,
                is_extended_id=True, data=data))
    writer.stop()
    return path


def _identify(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hil.cli", "identify", *args],
                          capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def refusals(tmp_path_factory: pytest.TempPathFactory) -> dict[str, subprocess.CompletedProcess]:
    d = tmp_path_factory.mktemp("identify")
    out = str(d / "m.toml")
    logs = {"short": [_write_log(d / "short.log", 3.0, 300.0)],
            "saturated": [_write_log(d / "sat.log", 12.0, 650.0)],
            "other": [_write_log(d / "other.log", 1.0, 300.0, ids_shift=0x7)]}
    # several logs need each one's payload, one per log
    logs["payloads"] = [*logs["short"], *logs["saturated"]]
    logs["payload-count"] = [*logs["short"], "--payload-1000kg", "3", "0"]
    # one process for the three (each start imports python-can and cantools)
    code = ("import sys, json\nfrom hil.cli import main\nres = {}\n"
            "for k, p in json.loads(sys.argv[1]).items():\n"
            "    try:\n        res[k] = main(['identify', *p, '--out', sys.argv[2]])\n"
            "    except SystemExit as e:\n        res[k] = e.code\n"
            "    print('@@', k, res[k], file=sys.stderr, flush=True)\n")
    proc = subprocess.run([sys.executable, "-c", code, json.dumps({k: [str(x) for x in v]
                                                                   for k, v in logs.items()}),
                           out],
                          capture_output=True, text=True, timeout=300)
    return {"proc": proc, "out": Path(out)}


@pytest.mark.parametrize(("kind", "words"), [
    ("short", "too short to identify"),
    ("saturated", "saturated"),
    ("other", "frames is defined in DBC"),
    ("payloads", "give each log's payload with --payload-1000kg"),
    ("payload-count", "give one per log"),
])
def test_a_log_that_cannot_be_fitted_gets_one_line(refusals, kind: str, words: str) -> None:
    err = refusals["proc"].stderr
    block = err.split(f"@@ {kind}")[0].rsplit("@@", 1)[-1]
    lines = [x for x in block.splitlines() if x.strip() and not x.startswith(" ")]
    assert f"@@ {kind} 2" in err, err[-2000:]
    msg = [x for x in lines if x.startswith("hil identify: error:")]
    assert len(msg) == 1 and words in msg[0], block
    assert "Traceback" not in block
    assert not refusals["out"].exists()


#: tests/data/identify-excitation-machine.blf: ``hil controller --lockstep --log`` and
#: ``hil emulator --lockstep`` as two processes on a swinghil bus
#: (``hil.harness.replay.make_reference(out, scenario=S, sensors="machine")``), S the
#: identify-excitation scenario with ``beta_e_scale = 0.7``, ``friction_scale = 0.7``,
#: ``leakage_scale = 2.0`` and ``machine`` a copy of the Table 2 machine with every I_c
#: coefficient x 1.2 and every I_cb coefficient x 0.8
MACHINE_LOG = Path(__file__).parents[2] / "data" / "identify-excitation-machine.blf"
TRUE_SCALES = {"k_Ic_const": 1.2, "k_Ic_q1": 1.2, "k_Ic_q12": 1.2, "k_Ic_q123": 1.2,
               "k_Icb": 0.8}
TRUE_BETA_SCALE = 0.7
TRUE_FRICTION_SCALE = 0.7
TRUE_LEAKAGE_SCALE = 2.0
POSES_DEG = ((30.0, 120.0, 90.0), (45.0, 90.0, 45.0), (60.0, 60.0, 0.0))


@pytest.fixture(scope="module")
def identified(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict, str]:
    d = tmp_path_factory.mktemp("identified")
    proc = _identify(str(MACHINE_LOG), "--out", str(d / "machine.toml"), "--report",
                     str(d / "report"))
    assert proc.returncode == 0, proc.stderr[-2000:]
    return d / "machine.toml", json.loads((d / "report" / "identify.json").read_text()), \
        proc.stdout


def test_the_identified_inertia_matches_the_machine_at_the_excited_poses(identified) -> None:
    """Within 5 % of the true I(q) at each of the excitation's poses (the scaled sum that
    the poses excite), from a machine 20 % heavier without payload, 20 % lighter with it."""
    from controller.model import MACHINE_FILE
    from plant_emulator.identify import inertia_columns, scaled_machine
    from plant_emulator.machine import load_machine_truth
    from plant_emulator.params import load_plant_params

    path, _, _ = identified
    m_L = load_plant_params().m_L
    nominal = load_machine_truth(MACHINE_FILE)
    truth = scaled_machine(nominal, TRUE_SCALES)
    fitted = load_machine_truth(path)  # the written file, read by the emulator's loader
    for pose in POSES_DEG:
        q = np.radians([pose])
        i_true = inertia_columns(truth, q, m_L).sum()
        i_fit = inertia_columns(fitted, q, m_L).sum()
        i_nom = inertia_columns(nominal, q, m_L).sum()
        assert i_fit == pytest.approx(i_true, rel=0.05), pose
        assert abs(i_fit - i_true) < 0.2 * abs(i_nom - i_true), pose  # far nearer than nominal


def test_friction_bulk_modulus_and_leakage_within_the_tolerances(identified) -> None:
    from plant_emulator.params import load_plant_params

    _, rep, out = identified
    p = load_plant_params()
    est = rep["estimates"]
    assert est["b_c"]["value"] == pytest.approx(TRUE_FRICTION_SCALE * p.b_c, rel=0.10)
    assert est["F_c"]["value"] == pytest.approx(TRUE_FRICTION_SCALE * p.F_c, rel=0.10)
    assert est["beta_e"]["value"] == pytest.approx(TRUE_BETA_SCALE * p.beta_e, rel=0.10)
    assert est["beta_e"]["nominal"] == p.beta_e
    for name in ("b_c", "F_c", "beta_e", "C_t"):
        assert est[name]["identifiable"] and est[name]["std_error"] > 0, name
    leak = TRUE_LEAKAGE_SCALE
    assert est["C_t"]["value"] == pytest.approx(leak * (p.C_im + 0.5 * p.C_em1), rel=0.10)
    assert est["C_im"]["value"] == pytest.approx(leak * p.C_im, rel=0.10)
    assert est["C_em"]["value"] == pytest.approx(leak * p.C_em1, rel=0.10)
    for q in rep["quality"].values():
        assert q["r2"] > 0.9 and q["rms"] > 0  # machine-grade noise: never a perfect fit
    assert "beta_e" in out and "not identifiable alone" in out  # the printed table


def test_the_machine_file_loads_as_the_controllers_nominal_model(identified) -> None:
    from controller.model import load_machine

    path, _, _ = identified
    model = load_machine(path)
    assert model is not None
    text = path.read_text()
    assert "[motion]" in text and "b_c_kNm_per_rad_s" in text and "beta_e_bar" in text


def test_the_report_predicts_the_held_out_tail_and_draws_it(identified) -> None:
    """The log's last --holdout-s seconds (default: the excitation's last segment) are not
    fitted; identify.json has the identified model's omega and P_L prediction error there,
    the printed table says it, and --report draws prediction.png beside residuals.png."""
    path, rep, out = identified
    pred = rep["prediction"]
    assert pred["holdout_s"] > 0 and len(pred["logs"]) == 1
    p = pred["logs"][0]
    assert 0 < p["rms_omega_rad_s"] < 0.03 * p["omega_span_rad_s"]
    assert 0 < p["rms_P_L_bar"] < 0.03 * p["P_L_span_bar"]
    assert "not fitted" in out
    for png in ("prediction.png", "residuals.png"):
        assert (path.parent / "report" / png).stat().st_size > 0, png

"""hil identify, end to end on emulated machines that differ from Table 2 by known factors
(tools/identify_table.py's MACHINES: inertia of the empty machine and of the payload +-20 %,
friction and bulk modulus +-30 %, leakage x 2): both excitation logs (3 t and the bucket
empty) recorded through the real bus path with the ``machine`` sensors (``hil controller
--lockstep --log`` and ``hil emulator --lockstep`` on a swinghil bus), identified by ``hil
identify``, and the identified machine file used as ARC-N's nominal model (``--model``) on
paper-flat and paper-slope with the true machine as the plant.

Slow (about 1-2 min on a quiet 2-core host, 5-6 min under a load of 10-30: four two-process
lockstep recordings of 57 s, two at a time, once for the module)."""

from __future__ import annotations

import importlib.util
import math
import sys
from pathlib import Path
from typing import Any

import pytest

# minutes of CPU (four logs recorded through the bus path): CI runs it beside the soak
pytestmark = [pytest.mark.slow, pytest.mark.identify_long]

REPO = Path(__file__).resolve().parents[3]


def _tool() -> Any:
    spec = importlib.util.spec_from_file_location("identify_table",
                                                  REPO / "tools" / "identify_table.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # its dataclasses look their module up by name
    spec.loader.exec_module(mod)
    return mod


TOOL = _tool()
NAMES = [m.name for m in TOOL.MACHINES]


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, Any]]:
    folder = tmp_path_factory.mktemp("identify-closed-loop")
    # each machine's two logs side by side (a lockstep pair keeps about one core busy)
    return {m.name: TOOL.evaluate(m, folder) for m in TOOL.MACHINES}


@pytest.mark.parametrize("name", NAMES)
def test_the_identified_inertia_is_within_5_percent_at_every_excited_pose_and_payload(
        evaluated, name: str) -> None:
    """I(q) = I_c(q) + m_L I_cb(q) at the excitation's three poses, loaded and empty (the
    scaled sum the logs excite): within 5 % of the truth and far nearer than Table 2's."""
    import numpy as np

    from controller.model import MACHINE_FILE
    from plant_emulator.identify import inertia_columns
    from plant_emulator.machine import load_machine_truth

    nominal = load_machine_truth(MACHINE_FILE)
    rows = evaluated[name]["inertia"]
    assert len(rows) == len(TOOL.POSES_DEG) * len(TOOL.EXCITATIONS)
    k = 0
    for _, mass in TOOL.EXCITATIONS:
        for pose in TOOL.POSES_DEG:
            label, i_true, i_fit = rows[k]
            k += 1
            i_nom = float(inertia_columns(nominal, np.radians([pose]), mass).sum())
            assert i_fit == pytest.approx(i_true, rel=0.05), label
            assert abs(i_fit - i_true) < 0.2 * abs(i_nom - i_true), label


@pytest.mark.parametrize("name", NAMES)
def test_friction_bulk_modulus_and_leakage_within_10_percent(evaluated, name: str) -> None:
    res = evaluated[name]
    est, truth = res["report"]["estimates"], res["truth"]
    for key in ("b_c", "F_c", "beta_e", "C_t", "C_im", "C_em"):
        assert est[key]["identifiable"], key
        assert est[key]["value"] == pytest.approx(truth[key], rel=0.10), key
        assert est[key]["std_error"] > 0, key
    for q in res["report"]["quality"].values():
        assert q["r2"] > 0.9 and q["rms"] > 0  # machine-grade noise: never a perfect fit


@pytest.mark.parametrize("name", NAMES)
def test_two_payloads_identify_the_payload_term_and_the_rest_is_reported_as_it_is(
        evaluated, name: str) -> None:
    """k_Icb (the payload's inertia) is identified alone from the two logs, close to the
    truth; what the logs do not excite alone has no standard error and the machine file says
    so, parameter by parameter."""
    res = evaluated[name]
    est = res["report"]["estimates"]
    assert est["k_Icb"]["identifiable"]
    assert est["k_Icb"]["value"] == pytest.approx(res["machine"]["I_cb"], rel=0.05)
    text = Path(res["identified"]).read_text()
    for key, e in est.items():
        if key in ("T_0", "C_t"):
            continue  # not machine file keys
        alone = f"# {key}: not identifiable alone"
        if e["identifiable"]:
            assert e["std_error"] is not None and math.isfinite(e["std_error"]), key
            assert alone not in text, key
        else:
            assert e["std_error"] is None, key
            assert alone in text, key


@pytest.mark.parametrize("name", NAMES)
def test_the_report_predicts_the_held_out_tails(evaluated, name: str) -> None:
    """Each log's last seconds (the links moving: poses the fit did not see held) are not
    fitted; the identified model predicts omega and P_L there within a few % of their span,
    and --report draws it."""
    rep = evaluated[name]["report"]
    logs = rep["prediction"]["logs"]
    assert len(logs) == len(TOOL.EXCITATIONS) and rep["prediction"]["holdout_s"] > 0
    for p in logs:
        assert 0 < p["rms_omega_rad_s"] < 0.03 * p["omega_span_rad_s"], p
        assert 0 < p["rms_P_L_bar"] < 0.03 * p["P_L_span_bar"], p
    folder = Path(evaluated[name]["identified"]).parent / f"report-{name}"
    assert (folder / "prediction.png").stat().st_size > 0
    assert (folder / "residuals.png").stat().st_size > 0


@pytest.mark.parametrize("scenario", TOOL.CLOSED_LOOP)
@pytest.mark.parametrize("name", NAMES)
def test_arc_n_with_the_identified_model_tracks_as_with_the_true_model(
        evaluated, name: str, scenario: str) -> None:
    """RMS e_omega of ARC-N with the identified machine file as its nominal model within 5 %
    of ARC-N with the true machine file, and better than with Table 2 where the mismatch is
    large (Table 2's RMS more than 1.2 times the true model's: on every machine here)."""
    r = evaluated[name]["closed_loop"][scenario]
    assert r["identified"] <= 1.05 * r["true"], r
    assert r["table2"] > 1.2 * r["true"], r  # these machines' mismatch is large
    assert r["identified"] < r["table2"], r

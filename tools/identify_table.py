"""docs/identification.md's measured tables, generated: ``hil identify`` on emulated machines
that differ from Table 2 by known factors, and the closed loop with each model.

``python tools/identify_table.py [--out DIR] [--no-doc]`` does, for every machine of
:data:`MACHINES`:

1. writes the machine's truth: a machine file (``controller/params/machine_table2.toml``'s
   format, every I_c term times ``I_c``, every I_cb term times ``I_cb``, the friction and
   hydraulics in ``[motion]`` / ``[motor]``) and the two excitation scenarios
   (``identify-excitation`` with 3 t and ``identify-excitation-empty``) on it
   (``machine``, ``beta_e_scale``, ``friction_scale``, ``leakage_scale``);
2. records each excitation through the real bus path with the ``machine`` sensor preset:
   ``hil controller --lockstep --log`` and ``hil emulator --lockstep`` as two processes on a
   ``swinghil`` bus (:func:`hil.harness.replay.make_reference`);
3. runs ``hil identify LOADED EMPTY --payload-1000kg 3 0 --out identified.toml --report``;
4. runs ARC-N (the ``arc-n`` set) in the batch loop on paper-flat and paper-slope with that
   machine as the plant and each model as the controller's nominal model (``--model``:
   :func:`controller.nominal.load_nominal_model`): Table 2, the true machine file, the
   identified one;

then rewrites the blocks between ``<!-- generated: identify-NAME -->`` and
``<!-- end generated -->`` in docs/identification.md (``--no-doc``: print only). The closed-
loop test (tests/hil/identify/test_identify_closed_loop.py) runs the same functions.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

DOC = REPO / "docs" / "identification.md"
BLOCK = re.compile(r"(<!-- generated: (?P<name>[\w-]+) -->\n)(?P<body>.*?)(<!-- end generated -->)",
                   re.S)
#: the excitation runs: (scenario, payload [1000 kg]) (the scenarios' own m_L_1000kg)
EXCITATIONS = (("identify-excitation", 3.0), ("identify-excitation-empty", 0.0))
#: the closed-loop scenarios (the paper's Section 4)
CLOSED_LOOP = ("paper-flat", "paper-slope")
#: the controller and its parameter set in the closed loop (ARC-N, the default set)
CONTROLLER, PARAMS = "arc", "arc-n"
#: the longest a recording may take [s]: a 57 s lockstep run takes ~20 s on a quiet 2-core
#: host; four at once under a load of 20-30 took over 300 s (make_reference's default)
RECORD_TIMEOUT_S = 1500.0
#: the excitation's link poses [deg] (plant_emulator/scenarios/identify-excitation.toml)
POSES_DEG = ((30.0, 120.0, 90.0), (45.0, 90.0, 45.0), (60.0, 60.0, 0.0))


@dataclass(frozen=True)
class Machine:
    """An emulated machine: Table 2 times these factors."""

    name: str
    I_c: float  #: every I_c coefficient times this
    I_cb: float  #: every I_cb coefficient times this
    beta_e: float  #: bulk modulus times this
    friction: float  #: b_c and F_c times this
    leakage: float  #: C_im, C_em1, C_em2 times this

    @property
    def label(self) -> str:
        return (f"I_c × {self.I_c:g}, I_cb × {self.I_cb:g}, β_e × {self.beta_e:g}, "
                f"friction × {self.friction:g}, leakage × {self.leakage:g}")


#: the test machines: the issue's factors (inertia +-20 %, friction and bulk modulus +-30 %,
#: leakage x 2), the inertia of the empty machine and the payload's moved apart
MACHINES = (
    Machine("A", I_c=1.2, I_cb=0.8, beta_e=0.7, friction=0.7, leakage=2.0),
    Machine("B", I_c=0.8, I_cb=1.2, beta_e=1.3, friction=1.3, leakage=2.0),
)


def truth_values(m: Machine) -> dict[str, float]:
    """The machine's friction and hydraulics (plant_emulator/params.toml's, times the
    factors), by the fit's names."""
    from plant_emulator.params import load_plant_params

    p = load_plant_params()
    return {"b_c": m.friction * p.b_c, "F_c": m.friction * p.F_c, "beta_e": m.beta_e * p.beta_e,
            "C_im": m.leakage * p.C_im, "C_em": m.leakage * 0.5 * (p.C_em1 + p.C_em2),
            "C_t": m.leakage * (p.C_im + 0.25 * (p.C_em1 + p.C_em2))}


def truth_machine(m: Machine) -> Any:
    """The machine's Table 2 polynomials with its inertia factors (a MachineTruth)."""
    from controller.model import MACHINE_FILE
    from plant_emulator.identify import INERTIA_GROUPS, scaled_machine
    from plant_emulator.machine import load_machine_truth

    return scaled_machine(load_machine_truth(MACHINE_FILE),
                          {**{g: m.I_c for g in INERTIA_GROUPS}, "k_Icb": m.I_cb})


def write_truth(m: Machine, folder: Path) -> Path:
    """The true machine file (the emulated machine and, as ``--model``, the true model)."""
    from hil.identify.machinefile import polynomials_text

    v = truth_values(m)
    path = folder / f"true-{m.name}.toml"
    path.write_text("\n".join([
        f"# The emulated test machine {m.name}: Table 2 with {m.label}",
        "# (tools/identify_table.py).", "",
        polynomials_text(truth_machine(m)),
        "[motion]", f"b_c_kNm_per_rad_s = {v['b_c']!r}", f"F_c_kNm = {v['F_c']!r}", "",
        "[motor]", f"beta_e_bar = {v['beta_e']!r}", f"C_im_Lmin_per_bar = {v['C_im']!r}",
        f"C_em1_Lmin_per_bar = {v['C_em']!r}", f"C_em2_Lmin_per_bar = {v['C_em']!r}", ""]))
    return path


def machine_scenario(m: Machine, base: str, folder: Path) -> Path:
    """The shipped scenario ``base`` on machine ``m`` (its truth file beside it)."""
    from plant_emulator.scenario import load_scenario

    src = Path(load_scenario(base).source).read_text()
    keys = (f'machine = "true-{m.name}.toml"\nbeta_e_scale = {m.beta_e!r}\n'
            f"friction_scale = {m.friction!r}\nleakage_scale = {m.leakage!r}\n")
    text, n = re.subn(r"^(m_L_1000kg = .*\n)", lambda x: x.group(1) + keys, src, count=1,
                      flags=re.M)
    if n != 1:
        raise SystemExit(f"scenario {base}: no m_L_1000kg line to add the machine after")
    path = folder / f"{base}-{m.name}.toml"
    path.write_text(text)
    return path


def record(m: Machine, folder: Path, workers: int = 2) -> list[Path]:
    """Both excitation logs of ``m`` (step 2 of the module doc), recorded side by side."""
    from hil.harness.replay import make_reference

    write_truth(m, folder)
    jobs = [(machine_scenario(m, base, folder), folder / f"{base}-{m.name}.blf")
            for base, _ in EXCITATIONS]
    with ThreadPoolExecutor(max_workers=workers) as pool:
        done = [pool.submit(make_reference, out, scenario=str(scn), sensors="machine",
                            timeout_s=RECORD_TIMEOUT_S) for scn, out in jobs]
        for f in done:
            f.result()
    return [out for _, out in jobs]


def identify(logs: list[Path], folder: Path, name: str) -> tuple[Path, dict[str, Any]]:
    """``hil identify`` on the logs (in this process): the machine file and identify.json."""
    from hil.cli import main

    out, report = folder / f"identified-{name}.toml", folder / f"report-{name}"
    rc = main(["identify", *map(str, logs), "--payload-1000kg",
               *(f"{mass:g}" for _, mass in EXCITATIONS), "--out", str(out),
               "--report", str(report)])
    if rc:
        raise SystemExit(f"hil identify failed ({rc}) on {logs}")
    return out, json.loads((report / "identify.json").read_text())


def inertia_rows(m: Machine, identified: Path) -> list[tuple[str, float, float]]:
    """(label, true, identified) I(q) [1000 kg*m^2] at each pose and payload excited."""
    import numpy as np

    from plant_emulator.identify import inertia_columns
    from plant_emulator.machine import load_machine_truth

    truth, fitted = truth_machine(m), load_machine_truth(identified)
    rows = []
    for _, mass in EXCITATIONS:
        for pose in POSES_DEG:
            q = np.radians([pose])
            rows.append((f"I(q) at ({pose[0]:g}, {pose[1]:g}, {pose[2]:g})°, {mass:g} t",
                         float(inertia_columns(truth, q, mass).sum()),
                         float(inertia_columns(fitted, q, mass).sum())))
    return rows


def closed_loop_rms(m: Machine, scenario: str, model: Path | None, folder: Path) -> float:
    """RMS e_omega [rad/s] of ARC-N on ``scenario`` with machine ``m`` as the plant and the
    machine file ``model`` as the controller's nominal model (None: Table 2)."""
    from controller.nominal import load_nominal_model
    from controller.params import load_controller_params
    from hil.sim.batch import run_batch
    from plant_emulator.scenario import load_scenario

    write_truth(m, folder)
    sc = load_scenario(machine_scenario(m, scenario, folder))
    run = run_batch(sc, CONTROLLER, load_controller_params(PARAMS),
                    model=load_nominal_model(model) if model is not None else None)
    return float(run.metrics["rms_e_w"])


def evaluate(m: Machine, folder: Path, logs: list[Path] | None = None, workers: int = 2
             ) -> dict[str, Any]:
    """Steps 1-4 of the module doc for machine ``m`` in ``folder`` (``logs``: recorded
    before by :func:`record`)."""
    logs = logs if logs is not None else record(m, folder, workers)
    identified, rep = identify(logs, folder, m.name)
    true_file = folder / f"true-{m.name}.toml"
    loop = {s: {"table2": closed_loop_rms(m, s, None, folder),
                "true": closed_loop_rms(m, s, true_file, folder),
                "identified": closed_loop_rms(m, s, identified, folder)} for s in CLOSED_LOOP}
    return {"machine": dataclasses.asdict(m), "logs": [str(x) for x in logs],
            "identified": str(identified), "report": rep, "inertia": inertia_rows(m, identified),
            "truth": truth_values(m), "closed_loop": loop}


def _pct(a: float, b: float) -> str:
    return f"{100.0 * (a / b - 1.0):+.1f} %"


def machine_table(res: dict[str, Any]) -> str:
    """True / identified / error of one machine."""
    est = res["report"]["estimates"]
    lines = ["| | true | identified ± standard error | error |", "|---|---|---|---|"]
    for label, t, f in res["inertia"]:
        lines.append(f"| {label} [1000 kg·m²] | {t:.1f} | {f:.1f} | {_pct(f, t)} |")
    units = {"b_c": "kN·m/(rad/s)", "F_c": "kN·m", "beta_e": "bar", "C_t": "(L/min)/bar",
             "C_im": "(L/min)/bar", "C_em": "(L/min)/bar"}
    for name, unit in units.items():
        e, t = est[name], res["truth"][name]
        se = f" ± {e['std_error']:.2g}" if e["std_error"] is not None else ""
        lines.append(f"| {name} [{unit}] | {t:.4g} | {e['value']:.4g}{se} | "
                     f"{_pct(e['value'], t)} |")
    alone = [n for n in ("k_Ic_const", "k_Ic_q1", "k_Ic_q12", "k_Ic_q123", "k_Icb")
             if not est[n]["identifiable"]]
    ks = ", ".join(f"{n} = {est[n]['value']:.3f}" + (f" ± {est[n]['std_error']:.2g}"
                                                     if est[n]["std_error"] is not None else "")
                   for n in ("k_Ic_const", "k_Ic_q1", "k_Ic_q12", "k_Ic_q123", "k_Icb"))
    m = res["machine"]
    lines += ["", f"Inertia scales (true: I_c groups {m['I_c']:g}, k_Icb {m['I_cb']:g}): {ks}; "
              f"not identifiable alone: {', '.join(alone) or 'none'}."]
    pred = res["report"].get("prediction", {}).get("logs", [])
    if pred:
        lines.append("Held-out tails (last {:g} s of each log, not fitted): ".format(
            res["report"]["prediction"]["holdout_s"]) + "; ".join(
            f"{Path(p['log']).name}: ω RMS {p['rms_omega_rad_s']:.2g} rad/s of a "
            f"{p['omega_span_rad_s']:.2g} span, P_L RMS {p['rms_P_L_bar']:.2g} bar of "
            f"{p['P_L_span_bar']:.3g}" for p in pred) + ".")
    return "\n".join(lines) + "\n"


def loop_table(results: list[dict[str, Any]]) -> str:
    """ARC-N's RMS e_omega with each model, every machine and scenario."""
    lines = ["| machine | scenario | Table 2 model | true machine file | identified machine "
             "file |", "|---|---|---|---|---|"]
    for res in results:
        for s, r in res["closed_loop"].items():
            lines.append(f"| {res['machine']['name']} | {s} | {r['table2']:.3e} | "
                         f"{r['true']:.3e} | {r['identified']:.3e} "
                         f"({_pct(r['identified'], r['true'])} on true) |")
    return "\n".join(lines) + "\n"


def blocks(results: list[dict[str, Any]]) -> dict[str, str]:
    """The generated blocks of docs/identification.md by name."""
    out = {"identify-machines": "\n".join(
        f"**Machine {r['machine']['name']}** ({Machine(**r['machine']).label}):\n\n"
        + machine_table(r) for r in results)}
    out["identify-closed-loop"] = loop_table(results)
    return out


def rewrite_doc(new: dict[str, str], doc: Path = DOC) -> None:
    text = doc.read_text()

    def sub(mt: re.Match) -> str:
        name = mt.group("name")
        return mt.group(1) + new[name] + mt.group(4) if name in new else mt.group(0)

    doc.write_text(BLOCK.sub(sub, text))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=None,
                    help="folder for the logs, machine files and reports (default: a temporary "
                    "one)")
    ap.add_argument("--no-doc", action="store_true", help="print the tables only")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="identify-table-") as tmp:
        folder = args.out or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        # each machine's two logs side by side (a lockstep pair keeps about one core busy)
        results = [evaluate(m, folder) for m in MACHINES]
        (folder / "identify-table.json").write_text(json.dumps(results, indent=2) + "\n")
        new = blocks(results)
        for name, body in new.items():
            print(f"<!-- {name} -->\n{body}")
        if not args.no_doc:
            rewrite_doc(new)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

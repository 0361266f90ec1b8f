"""``hil faults``: the fault matrix (hil/harness/faultmatrix.py): every fault of the fault policy
on the paper scenario in the deterministic co-simulation, each against its written-down
expectation; ``DIR/matrix.md`` + ``DIR/matrix.json``, exit code 1 when a row is not ok."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from hil.common.jsonsafe import json_safe
from hil.common.outputs import atomic_text, check_output_dir
from hil.common.progress import print_table, progress_bar, summary_table


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("faults", help="run the fault matrix and write matrix.md / matrix.json",
                       description="Injects every fault of the fault policy (frame, bus, "
                       "sensor and plant faults) into the paper scenario, one run each, "
                       "co-simulated in virtual time (deterministic, ~1 min), and judges each "
                       "run against the expectation written down for it (docs/faults.md). "
                       "Exit code 1 when any row is not ok.")
    p.add_argument("--out", type=Path, default=Path("runs/faults"), metavar="DIR",
                   help="where matrix.md, matrix.json (and with --keep-runs each run's "
                   "files) go (default runs/faults)")
    p.add_argument("--only", default="", metavar="TEXT",
                   help="run only the faults whose name contains TEXT (e.g. SWING_STATE)")
    p.add_argument("--keep-runs", action="store_true",
                   help="keep each run's ticks.csv, truth.csv, timeseries.csv and faults.csv "
                   "in DIR/NN/")
    p.set_defaults(func=cmd_faults)


def cmd_faults(args: argparse.Namespace) -> int:
    import tempfile

    from hil.harness.faultmatrix import CASES, markdown, run_matrix

    out = check_output_dir(args.out)
    cases = [c for c in CASES if args.only.lower() in c.name.lower()]
    if not cases:
        print(f"hil faults: no fault name contains {args.only!r}; the faults: "
              + ", ".join(c.name for c in CASES), file=sys.stderr)
        return 2
    with progress_bar(f"fault matrix ({len(cases)} runs)") as update, \
            tempfile.TemporaryDirectory(prefix="hil-faults-") as scratch:
        runs_dir = out if args.keep_runs else Path(scratch)
        rows = run_matrix(cases, out_dir=runs_dir,
                          progress=lambda i, n, _name: update(i / n))
        update(1.0)
    atomic_text(out / "matrix.md", markdown(rows))
    atomic_text(out / "matrix.json",
                json.dumps(json_safe([r.as_dict() for r in rows]), indent=2) + "\n")
    table = [(r.fault, r.expected, "yes" if r.detected else "no",
              "-" if r.time_to_safe_ms is None else r.time_to_safe_ms,
              "-" if r.reaction_ms is None else r.reaction_ms, r.max_abs_e_w,
              r.max_p_bar, "yes" if r.recovered else "no", r.lost_records,
              _dtcs(r.expected_dtcs), "yes" if r.ok else "NO: " + "; ".join(r.why))
             for r in rows]
    print_table(summary_table(
        "hil faults: the fault matrix (paper-flat, fault at 2 s)",
        ("fault", "expected", "detected", "to SAFE [ms]", "reaction [ms]",
         "max |e_w| [rad/s]", "max p [bar]",
         "recovered", "lost", "DTC SPN/FMI (UDS)", "ok"), table))
    bad = [r for r in rows if not r.ok]
    print(out / "matrix.md")
    print(out / "matrix.json")
    if bad:
        print(f"hil faults: {len(bad)} of {len(rows)} rows not ok: "
              + "; ".join(f"{r.fault}: {', '.join(r.why)}" for r in bad), file=sys.stderr)
        return 1
    return 0


def _dtcs(keys: list[str]) -> str:
    """The DTCs of a row as ``SPN/FMI (0xUDS)``, or ``-``."""
    from hil.diag.dtc import dtc_by_key

    table = dtc_by_key()
    return ", ".join(f"{table[k].spn}/{table[k].fmi} (0x{table[k].uds_dtc:06X})"
                     for k in keys) or "-"

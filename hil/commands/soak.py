"""``hil soak``: a long co-simulated run with a random fault schedule (hil/harness/soak.py):
no crash, traced memory flat after the first minute, no record lost, SAFE only on a fault;
``DIR/soak.json`` and ``DIR/memory.png``, exit code 1 when it is not ok."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from hil.commands import lab
from hil.commands.args import SEED, number
from hil.commands.signals import StopSignals
from hil.common.jsonsafe import json_safe
from hil.common.outputs import atomic_text, check_output_dir
from hil.common.progress import progress_bar


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("soak", help="long lockstep run with random faults: memory, records",
                       description="Co-simulates the repeated work cycle (20 s: swing, "
                       "neutral, swing back, neutral) for --minutes of simulated time with one "
                       "random fault per cycle (seeded), as fast as it goes, under tracemalloc "
                       "(about 4x slower: a 60 min soak takes ~50 min on 2 cores). Checks: no "
                       "crash, every tick and truth row on disk, every SAFE episode explained "
                       "by a fault and recovered, traced memory growth after the first minute "
                       "within the bound.")
    p.add_argument("--minutes", type=number(1.0, 1440.0), default=60.0,
                   help="simulated minutes (default 60)")
    p.add_argument("--seed", type=SEED, default=1, help="fault schedule and sensor noise seed")
    p.add_argument("--out", type=Path, default=Path("runs/soak"), metavar="DIR",
                   help="soak.json, memory.png, ticks.csv, truth.csv, faults.csv "
                   "(default runs/soak)")
    p.set_defaults(func=cmd_soak)


def cmd_soak(args: argparse.Namespace) -> int:
    lab.require(*lab.PLOTS)  # memory.png
    from hil.harness.soak import run_soak

    out = check_output_dir(args.out)
    with StopSignals() as signals, progress_bar(f"soak {args.minutes:g} min") as update:
        rep = run_soak(args.minutes * 60.0, seed=args.seed, out_dir=out, progress=update,
                       stop=signals.event)
    doc = json_safe(rep.as_dict())
    atomic_text(out / "soak.json", json.dumps(doc, indent=2) + "\n")
    _plot(rep.traced_mb, rep.growth_bound_mb, out / "memory.png")
    print(f"soak {rep.simulated_s / 60:g} min (seed {rep.seed}): {rep.periods} periods, "
          f"{rep.faults} faults, {rep.safe_episodes} SAFE episodes, lost records "
          f"{rep.lost_records}, traced memory growth {rep.growth_mb:.3f} MB "
          f"(bound {rep.growth_bound_mb:g}), peak {rep.peak_mb:.1f} MB, RMS e_w "
          f"{rep.rms_e_w:.3g} rad/s, final state {rep.final_state}")
    print(out / "soak.json")
    if signals.stopped:
        print("hil soak: stopped early; soak.json says how far it got", file=sys.stderr)
        return signals.exit_code
    if not rep.ok:
        print(f"hil soak: not ok: {'; '.join(rep.why)}", file=sys.stderr)
        return 1
    return 0


def _plot(samples: list[tuple[float, float]], bound: float, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hil.runs.plots import save_png

    fig, ax = plt.subplots(figsize=(8, 3.5))
    try:
        if samples:
            t = [s[0] / 60.0 for s in samples]
            mb = [s[1] for s in samples]
            ax.plot(t, mb, marker=".", label="traced memory")
            base = next((m for tt, m in samples if tt >= 60.0), mb[0])
            ax.axhline(base + bound, color="0.3", linestyle=":",
                       label=f"bound: value at 1 min + {bound:g} MB")
        ax.set_xlabel("simulated time [min]")
        ax.set_ylabel("tracemalloc [MB]")
        ax.set_title("hil soak: traced memory")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize="small")
        fig.tight_layout()
        save_png(fig, path)
    finally:
        plt.close(fig)

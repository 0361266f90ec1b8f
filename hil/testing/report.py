"""What ``--hil-report DIR`` writes (docs/testing.md, "Reports"):

- per test, in ``DIR/<test>/``: ``signals.png`` (one panel per signal the test asserted on,
  the bounds and the window drawn, the failure marked where it happened; matplotlib from the
  lab extra: without it no figure, and the report says so), ``metrics.json`` (the run's
  metrics, the checks and their outcome), ``can.asc`` (the frames the rig's bus carried, in
  Vector ASCII: CANoe, CANalyzer, python-can and ``hil log decode`` read it);
- per session: ``DIR/index.html``, one row per test with its outcome, duration, message and
  links to its files.

The junit properties (``--junitxml``) name the files: ``hil_figure``, ``hil_metrics``,
``hil_can_log`` (``hil_note`` when a figure could not be drawn).
"""

from __future__ import annotations

import html
import json
import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from hil.common.jsonsafe import json_safe
from hil.common.outputs import atomic_text

if TYPE_CHECKING:
    from hil.testing.rig import Rig

#: why a report has no figure without matplotlib (one line, what to install)
NO_MATPLOTLIB = "matplotlib is not installed: no figures (pip install 'swing-hil[lab]')"
#: the state panel's y ticks: the CTRL_STATUS state values and names (hil.can.frames.State)
_STATE_TICKS = ((0, "INIT"), (1, "ACTIVE"), (2, "SAFE"), (3, "FAULT"))


def test_folder(root: Path, nodeid: str) -> Path:
    """The folder of one test's files: its node id made a file name."""
    name = re.sub(r"[^A-Za-z0-9_.-]+", "_", nodeid).strip("_")[:150] or "test"
    return root / name


def write_test_report(rig: Rig, folder: Path, nodeid: str, outcome: str,
                      message: str = "", checks: Sequence[dict[str, Any]] | None = None
                      ) -> list[tuple[str, str]]:
    """The files of one test (module docstring); returns the junit properties naming them.
    ``checks``: the assertions this test made (default all of the rig's: a rig shared by
    several tests reports each test's own)."""
    checks = list(rig.checks if checks is None else checks)
    folder.mkdir(parents=True, exist_ok=True)
    props: list[tuple[str, str]] = []
    obs = rig.observed
    if obs is None:  # the test failed before the rig ran: nothing to show
        return [("hil_note", "the rig did not run")]
    metrics = {"test": nodeid, "outcome": outcome, "message": message,
               "config": {k: getattr(rig.config, k) for k in rig.config.__dataclass_fields__},
               "channel": rig.channel, "checks": checks, "metrics": obs.metrics,
               "dtcs": obs.dtcs, "rejects": obs.rejects, "plant_rejects": obs.plant_rejects,
               "fault_edges": [list(e) for e in obs.fault_edges]}
    mpath = atomic_text(folder / "metrics.json",
                        json.dumps(json_safe(metrics), indent=2, default=str) + "\n")
    props.append(("hil_metrics", str(mpath)))
    log = write_can_log(obs.frames, folder / "can.asc", rig.channel)
    props.append(("hil_can_log", str(log)))
    try:
        fig = plot_checks(rig, folder / "signals.png", title=nodeid, checks=checks)
    except ImportError:
        props.append(("hil_note", NO_MATPLOTLIB))
    else:
        if fig is not None:
            props.append(("hil_figure", str(fig)))
    return props


def write_can_log(frames: Sequence[tuple[float, int, bool, bytes, str]], path: Path,
                  channel: str) -> Path:
    """``frames`` (the rig's tap) as a CAN log; the suffix picks python-can's format."""
    import can

    del channel  # python-can's ASC writer numbers channels; the rig has one
    with can.Logger(str(path)) as writer:
        for t, fid, ext, data, direction in frames:
            writer.on_message_received(can.Message(
                timestamp=t, arbitration_id=fid, is_extended_id=ext, data=data,
                is_rx=direction == "rx", channel=0))
    return path


def plot_checks(rig: Rig, out: Path, title: str = "",
                checks: Sequence[dict[str, Any]] | None = None) -> Path | None:
    """One panel per signal the test asserted on (the state as a step line), the bounds as
    dotted lines, the window shaded and the failure marked (a red cross and line at its
    time); the injected faults as purple bands. None: nothing was asserted on a signal."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from hil.runs.plots import FIG_DPI, FIG_SIZE_IN, save_png

    obs = rig.observed
    assert obs is not None
    panels: list[dict[str, Any]] = []
    for c in rig.checks if checks is None else checks:
        if c["kind"] in ("signal", "state") and c["name"] in obs.series:
            panels.append(c)
    if not panels:
        return None
    t = np.asarray(obs.series["t"], dtype=float)
    w, h = FIG_SIZE_IN
    fig, axes = plt.subplots(len(panels), 1, figsize=(w, max(h, 2.4 * len(panels))),
                             sharex=True, squeeze=False)
    try:
        windows = _fault_windows(obs.fault_edges)
        for ax, c in zip(axes[:, 0], panels, strict=True):
            y = np.asarray(obs.series[c["name"]], dtype=float)
            step = c["kind"] == "state"
            if step:
                ax.step(t, y, where="post", color="tab:blue", lw=1.0, label="state")
                ax.set_yticks([v for v, _ in _STATE_TICKS], [n for _, n in _STATE_TICKS])
            else:
                ax.plot(t, y, color="tab:blue", lw=0.9, label=c["name"])
            for a, b, label in windows:
                ax.axvspan(a, min(b, float(t[-1]) if t.size else b), color="tab:purple",
                           alpha=0.12, lw=0)
                ax.annotate(label, (a, 1.0), xycoords=("data", "axes fraction"), fontsize=6,
                            rotation=90, va="top", ha="right", color="tab:purple")
            if c.get("between"):
                a, b = c["between"]
                ax.axvspan(a, b, color="tab:green", alpha=0.08, lw=0, label="checked window")
            for key, v in (c.get("bounds") or {}).items():
                if v is None:
                    continue
                for level in ((v, -v) if key == "abs_max" else (v,)):
                    ax.axhline(level, color="0.3", ls=":", lw=1.0)
            if c["failed_at"] is not None:
                tf, vf = c["failed_at"]
                ax.axvline(tf, color="tab:red", lw=1.0)
                if isinstance(vf, (int, float)) and math.isfinite(vf):
                    ax.plot([tf], [vf], "x", color="tab:red", ms=9, mew=2, label="failed here")
                ax.set_title(("FAILED: " + c["text"])[:110], fontsize=8, color="tab:red")
            else:
                ax.set_title(c["text"][:110], fontsize=8)
            ax.grid(True, alpha=0.3)
            ax.legend(loc="best", fontsize="x-small")
        axes[-1, 0].set_xlabel("t [s]")
        if title:
            fig.suptitle(title[:120], fontsize=9)
        fig.tight_layout()
        save_png(fig, out, dpi=FIG_DPI)
    finally:
        plt.close(fig)
    return out


def _fault_windows(edges: Sequence[tuple[float, str, str | None, str]]
                   ) -> list[tuple[float, float, str]]:
    from hil.faults.plan import fault_record, windows_from_records

    return windows_from_records([fault_record(e) for e in edges])


def write_summary(path: Path, rows: Sequence[Mapping[str, Any]], notes: Sequence[str] = ()
                  ) -> Path:
    """``index.html``: one row per test (nodeid, outcome, duration [s], message, files)."""
    base = path.parent
    body = []
    counts: dict[str, int] = {}
    for r in rows:
        counts[r["outcome"]] = counts.get(r["outcome"], 0) + 1
        links = []
        for name, value in r.get("properties", ()):
            if name == "hil_note":
                links.append(html.escape(str(value)))
                continue
            p = Path(str(value))
            rel = p.relative_to(base) if p.is_relative_to(base) else p
            label = {"hil_figure": "figure", "hil_metrics": "metrics",
                     "hil_can_log": "CAN log"}.get(name, name)
            links.append(f'<a href="{html.escape(str(rel))}">{label}</a>')
            if name == "hil_figure":
                links.append(f'<br><img src="{html.escape(str(rel))}" width="480">')
        colour = {"passed": "#dfd", "failed": "#fdd"}.get(r["outcome"], "#eee")
        body.append(
            f'<tr style="background:{colour}"><td>{html.escape(r["nodeid"])}</td>'
            f'<td>{html.escape(r["outcome"])}</td><td>{r["duration_s"]:.2f}</td>'
            f'<td><pre>{html.escape(r.get("message", ""))}</pre></td>'
            f'<td>{" ".join(links)}</td></tr>')
    total = ", ".join(f"{n} {k}" for k, n in sorted(counts.items())) or "no rig tests"
    note_html = "".join(f"<p>{html.escape(n)}</p>" for n in notes)
    text = ("<!DOCTYPE html>\n<html><head><meta charset=\"utf-8\"><title>swing-hil tests"
            "</title></head><body>\n<h1>swing-hil HIL tests</h1>\n"
            f"<p>{html.escape(total)}</p>{note_html}\n"
            "<table border=\"1\" cellpadding=\"4\" style=\"border-collapse:collapse\">\n"
            "<tr><th>test</th><th>outcome</th><th>duration [s]</th><th>message</th>"
            "<th>files</th></tr>\n" + "\n".join(body) + "\n</table></body></html>\n")
    return atomic_text(path, text)

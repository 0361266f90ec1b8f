"""A campaign's folder: the request, the finished rows as they come, the merged table.

Layout of ``DIR`` (``hil campaign --out DIR``)::

    campaign.json          the request (hil.sim.campaign_spec.CampaignSpec) and its digest
    parts/part-*.parquet   the rows of each finished task, one small file each, written to a
                           temporary name and renamed (a kill leaves only whole parts)
    results.parquet        every finished row, one per variant and controller, sorted
                           (merged from the parts at the end of every run of the command)

Resuming: the same arguments find ``campaign.json`` with the same digest and skip every
variant whose rows (one per controller) are in the parts; different arguments, or the same
arguments over changed inputs (the values of the parameter set, scenario, plant or machine,
or the code that computes a row: :attr:`CampaignSpec.inputs`), are refused with one line
naming what changed (a folder holds one campaign); ``fresh`` discards the old rows instead.
Only whole variants count as finished. A part that cannot be read (cut short by a full disk
or a crash of the file system) is removed and said so: its variants run again.
"""

from __future__ import annotations

import collections
import contextlib
import functools
import json
import math
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from hil.common.outputs import OutputPathError, atomic_path, atomic_text, check_output_dir
from hil.sim.campaign_metrics import COLUMNS
from hil.sim.campaign_spec import DIMENSIONS, INPUT_NAMES, CampaignError, CampaignSpec

SPEC_FILE = "campaign.json"
PARTS = "parts"
RESULTS = "results.parquet"
SUMMARY = "summary.json"
#: the most one PNG map takes: a fixed-size figure at 90 dpi, so bounded by its pixels
#: whatever the number of rows [bytes]
MAP_BYTES_MAX = 1_000_000
#: the most summary.json takes (a few quantiles per controller) [bytes]
SUMMARY_BYTES_MAX = 100_000
#: rows of the sample table whose parquet size is scaled up to a large results.parquet
SIZE_SAMPLE_ROWS = 4096


def schema() -> Any:
    """The pyarrow schema of results.parquet (and of every part)."""
    import pyarrow as pa

    fields = [pa.field("variant", pa.int64()), pa.field("controller", pa.string())]
    fields += [pa.field(d, pa.float64()) for d in DIMENSIONS]
    fields += [pa.field(n, pa.float64()) for n in ("rms_e_w", "max_abs_e_w", "max_p1",
                                                   "max_p2", "relief_open_s",
                                                   "spool_saturated_fraction")]
    fields += [pa.field("spool_sign_changes", pa.int64()), pa.field("chatter", pa.bool_()),
               pa.field("unstable", pa.bool_()), pa.field("seconds", pa.float64())]
    s = pa.schema(fields)
    assert tuple(s.names) == COLUMNS
    return s


def _write_parquet(path: Path, rows: Sequence[dict[str, Any]]) -> Any:
    """``rows`` as a parquet file at ``path``, written to a temporary name and renamed; a
    failed write (a full disk) is an :class:`OutputPathError` naming ``path``. Returns the
    table written (a ``pyarrow.Table``)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pylist([{c: r[c] for c in COLUMNS} for r in rows], schema=schema())
    try:
        with atomic_path(path, suffix=".tmp") as tmp:  # (.tmp: what a repair looks for)
            pq.write_table(table, tmp)
    except OSError as exc:  # pyarrow's write errors are OSErrors too
        raise _write_error(path, exc) from None
    return table


def _write_error(path: Path, exc: OSError) -> OutputPathError:
    return OutputPathError(f"--out: cannot write {path}: {exc.strerror or exc}; the rows "
                           "written before are kept (free some space, then run the same "
                           "command again to resume)")


@functools.lru_cache(maxsize=64)
def parquet_bytes(n_rows: int, n_controllers: int = 3) -> int:
    """The size of a parquet file of ``n_rows`` rows as this module writes it [bytes]: a
    table of that many random rows (random floats compress as little as real metrics do)
    written to memory; above :data:`SIZE_SAMPLE_ROWS` rows that sample's size scaled."""
    import io

    import numpy as np
    import pyarrow as pa
    import pyarrow.parquet as pq

    n = min(n_rows, SIZE_SAMPLE_ROWS)
    rng = np.random.default_rng(0)
    cols: dict[str, Any] = {}
    for f in schema():
        if f.name == "variant":
            cols[f.name] = np.arange(n) // n_controllers
        elif f.name == "controller":
            cols[f.name] = [f"c{k % n_controllers}" for k in range(n)]
        elif pa.types.is_boolean(f.type):
            cols[f.name] = rng.random(n) < 0.5
        elif pa.types.is_integer(f.type):
            cols[f.name] = rng.integers(0, 1000, n)
        else:
            cols[f.name] = rng.random(n)
    buf = io.BytesIO()
    pq.write_table(pa.table(cols, schema=schema()), buf)
    size = buf.tell()
    return size if n_rows <= n else math.ceil(size * n_rows / n)


def disk_needed(root: Path, task_rows: Sequence[int], total_rows: int, n_controllers: int,
                maps: int) -> int:
    """What a run of the campaign will add to folder ``root`` at most [bytes]: a part per
    task (``task_rows``: rows of each), the new ``results.parquet`` of ``total_rows`` rows
    (written beside the old one, then renamed), summary.json and ``maps`` PNG maps."""
    sizes = collections.Counter(task_rows)
    need = sum(k * parquet_bytes(rows, n_controllers) for rows, k in sizes.items())
    need += parquet_bytes(total_rows, n_controllers) + SUMMARY_BYTES_MAX + maps * MAP_BYTES_MAX
    return need


def read_rows(path: Path) -> list[dict[str, Any]]:
    """The rows of a parquet file written here (results.parquet or a part)."""
    import pyarrow.parquet as pq

    return pq.read_table(path).to_pylist()  # type: ignore[no-any-return]


class CampaignStore:
    """The folder of one campaign (see the module doc)."""

    def __init__(self, root: Path, spec: CampaignSpec,
                 notify: Callable[[str], None] | None = None) -> None:
        self.root = root
        self.spec = spec
        self.parts = root / PARTS
        self.notify = notify or (lambda message: None)
        #: the rows of the parts this store wrote, as read_rows gives them back (rows()
        #: reads only the others: 250 part files of a 1000-variant campaign cost ~0.5 s)
        self._written: dict[Path, list[dict[str, Any]]] = {}

    @classmethod
    def open(cls, root: Path | str, spec: CampaignSpec, fresh: bool = False,
             notify: Callable[[str], None] | None = None) -> CampaignStore:
        """Create ``root`` for ``spec`` or reopen it for the same request (``fresh``: discard
        what an earlier campaign left there first). ``notify`` gets one-line notices."""
        root = check_output_dir(root)
        doc_path = root / SPEC_FILE
        if fresh:
            removed = _discard(root)
            if removed and notify is not None:
                notify(f"--fresh: removed the {removed} file(s) of the earlier campaign in "
                       f"{root}")
        if doc_path.exists():
            try:
                old = json.loads(doc_path.read_text())
                old_spec = CampaignSpec.from_doc(old["spec"])
            except CampaignError as exc:
                raise CampaignError(f"--out {root}: holds {exc}; choose another --out"
                                    ) from None
            except (OSError, ValueError, KeyError, TypeError):
                raise CampaignError(f"--out {root}: {SPEC_FILE} is unreadable; remove the "
                                    "folder or choose another --out") from None
            if old_spec.rows_key() != spec.rows_key():
                a, b = old_spec.rows_key(), spec.rows_key()
                diff = [k for k in a if a[k] != b.get(k) and k not in ("inputs",
                                                                       "scenario_digest")]
                if diff:
                    raise CampaignError(
                        f"--out {root}: holds a campaign with other arguments "
                        f"({', '.join(diff)} differ); run with the same arguments to resume "
                        "it, add --fresh to discard its rows and start again, or choose "
                        "another --out")
                old_in, new_in = dict(old_spec.inputs), dict(spec.inputs)
                changed = [INPUT_NAMES.get(k, k) for k in {**old_in, **new_in}
                           if old_in.get(k) != new_in.get(k)]
                what = (f"its rows were computed with other inputs than now: "
                        f"{'; '.join(changed)} changed since" if old_in else
                        "its rows were written before a campaign recorded its inputs, so "
                        "they cannot be checked against today's")
                raise CampaignError(f"--out {root}: {what}; add --fresh to discard those "
                                    "rows and start again, or choose another --out")
        elif any((root / PARTS).glob("part-*.parquet")) or (root / RESULTS).exists():
            raise CampaignError(f"--out {root}: holds campaign results without {SPEC_FILE}; "
                                "choose another --out")
        store = cls(root, spec, notify)
        try:
            store.parts.mkdir(exist_ok=True)
        except OSError as exc:
            raise OutputPathError(f"--out {root}: cannot create {PARTS}/ "
                                  f"({exc.strerror or exc})") from None
        try:
            atomic_text(doc_path, json.dumps({"spec": spec.to_doc(), "digest": spec.digest()},
                                             indent=2) + "\n")
        except OSError as exc:
            raise _write_error(doc_path, exc) from None
        # pyarrow loaded now, before any worker starts: imported at the first finished task
        # instead, it held that task's part back for a second or more on a loaded machine
        # while the workers ran on (a stop then found most of the work done, unsaved)
        import pyarrow.parquet  # noqa: F401

        for stale in store.parts.glob(".part-*.tmp"):  # a write cut short by a kill
            with contextlib.suppress(OSError):
                stale.unlink()
        return store

    def part_files(self) -> list[Path]:
        return sorted(self.parts.glob("part-*.parquet"))

    def rows(self) -> list[dict[str, Any]]:
        """Every finished row, one per (variant, controller), sorted by variant then by the
        request's controller order."""
        order = {c: i for i, c in enumerate(self.spec.controllers)}
        seen: dict[tuple[int, str], dict[str, Any]] = {}
        for path in self.part_files():
            try:
                part = self._written.get(path) or read_rows(path)
            except (OSError, ValueError) as exc:  # pyarrow.ArrowInvalid is a ValueError
                with contextlib.suppress(OSError):
                    path.unlink()
                why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                self.notify(f"{path}: unreadable ({why}), removed: its variants run again")
                continue
            for r in part:
                seen.setdefault((r["variant"], r["controller"]), r)
        return sorted(seen.values(), key=lambda r: (r["variant"], order[r["controller"]]))

    def finished_variants(self, n_controllers: int) -> set[int]:
        """Variants whose rows for every controller are stored."""
        count: dict[int, int] = {}
        for r in self.rows():
            count[r["variant"]] = count.get(r["variant"], 0) + 1
        return {k for k, n in count.items() if n >= n_controllers}

    def write_part(self, rows: Sequence[dict[str, Any]]) -> Path | None:
        """Persist one task's rows (a new part file) at once."""
        if not rows:
            return None
        first = min(r["variant"] for r in rows)
        path = self.parts / f"part-{first:07d}-{uuid.uuid4().hex[:8]}.parquet"
        self._written[path] = _write_parquet(path, rows).to_pylist()
        return path

    def merge(self, rows: Sequence[dict[str, Any]]) -> list[Path]:
        """``results.parquet`` from ``rows`` (the sorted union of the parts)."""
        path = self.root / RESULTS
        _write_parquet(path, rows)
        return [path]


def _discard(root: Path) -> int:
    """Remove what a campaign writes into ``root`` (and nothing else); returns how many."""
    victims = [root / SPEC_FILE, root / RESULTS, root / SUMMARY,
               *root.glob("map_*.png"), *(root / PARTS).glob("part-*.parquet"),
               *(root / PARTS).glob(".part-*.tmp")]
    n = 0
    for path in victims:
        try:
            path.unlink()
            n += 1
        except FileNotFoundError:
            pass
        except OSError as exc:
            raise OutputPathError(f"--fresh: cannot remove {path} ({exc.strerror or exc})"
                                  ) from None
    return n

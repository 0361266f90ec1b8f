"""A campaign's folder: the request, the finished rows as they come, the merged table.

Layout of ``DIR`` (``hil campaign --out DIR``)::

    campaign.json          the request (hil.sim.campaign.CampaignSpec) and its digest
    parts/part-*.parquet   the rows of each finished task, one small file each, written to a
                           temporary name and renamed (a kill leaves only whole parts)
    results.parquet        every finished row, one per variant and controller, sorted
                           (merged from the parts at the end of every run of the command)

Resuming: the same arguments find ``campaign.json`` with the same digest and skip every
variant whose rows (one per controller) are in the parts; different arguments are refused
with one line (a folder holds one campaign). Only whole variants count as finished.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
import uuid
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hil.runs.outputs import OutputPathError, atomic_text, check_output_dir
from hil.sim.campaign import COLUMNS, DIMENSIONS, CampaignError, CampaignSpec

SPEC_FILE = "campaign.json"
PARTS = "parts"
RESULTS = "results.parquet"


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


def _write_parquet(path: Path, rows: Sequence[dict[str, Any]]) -> None:
    """``rows`` as a parquet file at ``path``, written to a temporary name and renamed."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.Table.from_pylist([{c: r[c] for c in COLUMNS} for r in rows], schema=schema())
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        pq.write_table(table, tmp)
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def read_rows(path: Path) -> list[dict[str, Any]]:
    """The rows of a parquet file written here (results.parquet or a part)."""
    import pyarrow.parquet as pq

    return pq.read_table(path).to_pylist()  # type: ignore[no-any-return]


class CampaignStore:
    """The folder of one campaign (see the module doc)."""

    def __init__(self, root: Path, spec: CampaignSpec) -> None:
        self.root = root
        self.spec = spec
        self.parts = root / PARTS

    @classmethod
    def open(cls, root: Path | str, spec: CampaignSpec) -> CampaignStore:
        """Create ``root`` for ``spec`` or reopen it for the same request."""
        root = check_output_dir(root)
        doc_path = root / SPEC_FILE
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
                diff = [k for k in a if a[k] != b.get(k)]
                raise CampaignError(
                    f"--out {root}: holds a campaign with other arguments ({', '.join(diff)} "
                    "differ); run with the same arguments to resume it, or choose another "
                    "--out")
        elif (root / PARTS).exists() or (root / RESULTS).exists():
            raise CampaignError(f"--out {root}: holds campaign results without {SPEC_FILE}; "
                                "choose another --out")
        store = cls(root, spec)
        try:
            store.parts.mkdir(exist_ok=True)
        except OSError as exc:
            raise OutputPathError(f"--out {root}: cannot create {PARTS}/ "
                                  f"({exc.strerror or exc})") from None
        atomic_text(doc_path, json.dumps({"spec": spec.to_doc(), "digest": spec.digest()},
                                         indent=2) + "\n")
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
            for r in read_rows(path):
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
        _write_parquet(path, rows)
        return path

    def merge(self, rows: Sequence[dict[str, Any]]) -> list[Path]:
        """``results.parquet`` from ``rows`` (the sorted union of the parts)."""
        path = self.root / RESULTS
        _write_parquet(path, rows)
        return [path]

"""What a telemetry record is on the wire and in a file: a sample's JSON payload as records,
the publishing session of a sample, the fields that make a record, JSON Lines recordings read
back, and the ``seq`` gap tracker every telemetry tool (and the dashboard) counts with.

Nothing here opens a Zenoh session or draws anything (docs/telemetry.md: record fields).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: the fields that make a JSON object a telemetry record (docs/telemetry.schema.json)
RECORD_KEYS = ("schema", "seq", "t_mono", "state")


class TelemetryToolError(RuntimeError):
    """A telemetry tool cannot do what was asked (bad file, nobody answering, ...)."""

    user_error = True


# -- sequence tracking ---------------------------------------------------------------------

@dataclass
class SeqTracker:
    """Counts records and finds gaps in ``seq`` (which increases by exactly 1 per tick).

    A ``seq`` lower than or equal to the last one is a restart of the publisher (or a
    duplicate): counted in ``restarts`` and tracking continues from it.
    """

    count: int = 0
    first: int | None = None
    last: int | None = None
    missing: int = 0
    restarts: int = 0
    gaps: list[tuple[int, int]] = field(default_factory=list)  #: (first, last) missing seq

    def update(self, seq: int) -> tuple[int, int] | None:
        """Account one received ``seq``; returns the (first, last) missing seq of a new gap."""
        self.count += 1
        gap = None
        if self.last is None:
            self.first = seq
        elif seq == self.last + 1:
            pass
        elif seq > self.last + 1:
            gap = (self.last + 1, seq - 1)
            self.gaps.append(gap)
            self.missing += seq - 1 - self.last
        else:
            self.restarts += 1
        self.last = seq
        return gap

    def summary(self) -> dict[str, Any]:
        return {"records": self.count, "first_seq": self.first, "last_seq": self.last,
                "gaps": len(self.gaps), "missing": self.missing, "restarts": self.restarts}


def parse_payload(text: str) -> list[dict[str, Any]]:
    """A sample's JSON payload as a list of records (an object, or an array of objects); a
    ValueError for anything else, also for one nested too deeply to parse (a payload comes
    from any session on the network, a line from any file)."""
    try:
        data = json.loads(text)
    except RecursionError:
        raise ValueError("arrays or objects nested too deeply") from None
    if isinstance(data, dict):
        return [data]
    if isinstance(data, list) and all(isinstance(x, dict) for x in data):
        return data
    raise ValueError("payload is neither a JSON object nor an array of objects")



def payload_text(sample: Any) -> str:
    """A Zenoh sample's payload as text."""
    return sample.payload.to_string()


def sample_source(sample: Any) -> str | None:
    """The zid (hex) of the session that published ``sample``, from its source info (None
    when the publisher sent none: not a swing-hil publisher)."""
    info = getattr(sample, "source_info", None)
    if info is None:
        return None
    try:
        return str(info.source_id.zid)
    except Exception:  # noqa: BLE001 - unstable API
        return None


def short_zid(zid: str | None) -> str:
    """A zid for people (the first 8 hex digits), or ``unknown``."""
    return zid[:8] if zid else "unknown"


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    """Every record of a JSON Lines recording (blank lines skipped; errors name file:line)."""
    path = Path(path)
    try:
        fh = path.open(encoding="utf-8")
    except OSError as exc:
        raise TelemetryToolError(f"{path}: cannot read: {exc.strerror or exc}") from None
    records: list[dict[str, Any]] = []
    lineno = 0
    try:
        with fh:
            for lineno, line in enumerate(fh, start=1):
                if not line.strip():
                    continue
                try:
                    records.extend(parse_payload(line))
                except ValueError as exc:
                    raise TelemetryToolError(
                        f"{path}:{lineno}: not a JSON telemetry record ({exc}); a recording "
                        "has one JSON object per line") from None
    except UnicodeDecodeError:
        raise TelemetryToolError(
            f"{path}:{lineno + 1}: not a text file (expected JSON Lines written by "
            "hil telemetry record)") from None
    return records


def is_record(obj: dict[str, Any]) -> bool:
    """True for a controller telemetry record (not an event, a status or foreign JSON)."""
    return all(k in obj for k in RECORD_KEYS) and "kind" not in obj

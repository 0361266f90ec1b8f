"""The one fault memory: DTC records read by J1939-73 (DM1 active, DM2 previously active,
DM3/DM11 clears) and by UDS (ISO 14229 ReadDTCInformation, ClearDiagnosticInformation).

A record per DTC of the table (so the memory is bounded by the table, and by
``max_records``): occurrence count (J1939-73 OC, saturating at 126), first and last time it
was seen failing, the freeze frames of its first and latest occurrence, and what the ISO
14229 status byte is made of. It is kept across restarts in a JSON file written atomically
(:func:`hil.common.outputs.atomic_text`) whenever a record appears, ends, heals or is
cleared, and on :meth:`FaultMemory.flush`.

"Present" is what the last :meth:`FaultMemory.update` was told (the fault policy's current
faults); "active" (DM1) is present, or gone for less than the table's ``heal_s``; an active
DTC whose fault went away for good becomes "previously active" (DM2). Thread-safe: one lock;
the tick thread never calls it (a feeder hands it the tick's changes, hil/diag/feed.py).
Semantics in docs/spec/diagnostics.md ("The fault memory").
"""

from __future__ import annotations

import json
import logging
import math
import threading
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

from hil.common.outputs import atomic_text, write_failure
from hil.diag.dtc import DtcDef, dtc_table
from hil.diag.dtc import heal_s as table_heal_s

__all__ = ["OC_MAX", "DtcRecord", "FaultMemory", "Status"]

log = logging.getLogger("hil.diag.memory")

OC_MAX = 126  #: J1939-73: occurrence count 0..126 (127 = not available)
_FILE_VERSION = 1


class Status:
    """ISO 14229-1 DTC status byte bits (D.2 "DTCStatusMask")."""

    TEST_FAILED = 0x01
    TEST_FAILED_THIS_OPERATION_CYCLE = 0x02
    PENDING_DTC = 0x04
    CONFIRMED_DTC = 0x08
    TEST_NOT_COMPLETED_SINCE_LAST_CLEAR = 0x10
    TEST_FAILED_SINCE_LAST_CLEAR = 0x20
    TEST_NOT_COMPLETED_THIS_OPERATION_CYCLE = 0x40
    WARNING_INDICATOR_REQUESTED = 0x80
    #: the bits this server supports (ReadDTCInformation's DTCStatusAvailabilityMask)
    AVAILABILITY_MASK = 0xFF


@dataclass
class _Entry:
    """What the memory keeps of one DTC (persisted)."""

    occurrences: int = 0
    first_t_s: float = 0.0
    last_t_s: float = 0.0
    first_snapshot: dict[str, float | str] = field(default_factory=dict)
    snapshot: dict[str, float | str] = field(default_factory=dict)
    present: bool = False  #: failing now (the last update)
    active: bool = False  #: DM1: present, or gone for less than heal_s
    gone_t_s: float = 0.0  #: when it stopped being present [s]
    failed_this_cycle: bool = False
    failed_last_cycle: bool = False
    seq: int = 0  #: the memory's occurrence sequence number at its latest occurrence

    def to_json(self, key: str) -> dict:
        return {"key": key, "occurrences": self.occurrences, "first_t_s": self.first_t_s,
                "last_t_s": self.last_t_s, "first_snapshot": self.first_snapshot,
                "snapshot": self.snapshot, "active": self.active,
                "failed_this_cycle": self.failed_this_cycle,
                "failed_last_cycle": self.failed_last_cycle, "seq": self.seq}


@dataclass(frozen=True)
class DtcRecord:
    """A DTC in the memory, as both views read it."""

    defn: DtcDef
    occurrences: int  #: J1939-73 occurrence count (0..126)
    first_t_s: float  #: time of the first occurrence since the last clear [s] (the feeder's clock)
    last_t_s: float  #: the last time it was seen failing [s]
    uds_status: int  #: ISO 14229 DTC status byte (:class:`Status`)
    snapshot: Mapping[str, float | str]  #: freeze frame of the latest occurrence
    first_snapshot: Mapping[str, float | str]  #: freeze frame of the first occurrence
    present: bool  #: failing now
    active: bool  #: in DM1 (present, or healing)


class FaultMemory:
    """The DTC records of the controller, persisted to ``path`` (None: in memory only).

    ``table``: the DTCs it may hold (default: the shipped table); ``max_records``: at most
    this many records (default: one per DTC of the table); when full, the previously active
    record with the oldest occurrence makes room, and a new DTC with no room (every record
    active) is counted in :attr:`dropped`. ``heal_s`` [s]: how long a DTC stays active
    after its fault went away (default: the table file's ``memory.heal_s``).
    """

    def __init__(self, path: Path | None, table: Iterable[DtcDef] | None = None,
                 max_records: int | None = None, heal_s: float | None = None) -> None:
        self._defs: dict[str, DtcDef] = {d.key: d for d in (dtc_table() if table is None
                                                            else table)}
        self.path = Path(path) if path is not None else None
        self.max_records = len(self._defs) if max_records is None else int(max_records)
        if self.max_records < 1:
            raise ValueError(f"FaultMemory: max_records must be >= 1, got {max_records}")
        self.heal_s = table_heal_s() if heal_s is None else float(heal_s)
        self._lock = threading.RLock()
        self._entries: dict[str, _Entry] = {}
        self._seq = 0
        self._tested_since_clear = False
        self._tested_this_cycle = False
        self._cycle_begun = False  #: new_operation_cycle was called (this process)
        self.dropped = 0  #: new DTCs not stored: the memory was full of active ones
        self.unknown_keys: set[str] = set()  #: keys given to update() that have no DTC
        self.write_error: str | None = None  #: the last failed write (None: none failed)
        self.writes = 0  #: files written
        self._load()

    # ------------------------------------------------------------------ persistence
    def _load(self) -> None:
        if self.path is None or not self.path.exists():
            return
        try:
            data = json.loads(self.path.read_text(encoding="utf-8"))
            if data.get("version") != _FILE_VERSION:
                raise ValueError(f"version {data.get('version')!r}, expected {_FILE_VERSION}")
            entries = {}
            for row in data["records"]:
                key = row["key"]
                if key not in self._defs:
                    log.warning("%s: DTC %r is not in the table any more: dropped",
                                self.path, key)
                    continue
                entries[key] = _Entry(
                    occurrences=min(int(row["occurrences"]), OC_MAX),
                    first_t_s=float(row["first_t_s"]), last_t_s=float(row["last_t_s"]),
                    first_snapshot=dict(row["first_snapshot"]),
                    snapshot=dict(row["snapshot"]), active=bool(row["active"]),
                    failed_this_cycle=bool(row["failed_this_cycle"]),
                    failed_last_cycle=bool(row["failed_last_cycle"]), seq=int(row["seq"]))
            seq = int(data["seq"])
            tested = bool(data["tested_since_clear"])
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
            log.warning("%s: fault memory unreadable (%s): starting with an empty one; the "
                        "file is replaced at the next change", self.path, exc)
            return
        self._entries = dict(list(entries.items())[-self.max_records:])
        self._seq = seq
        self._tested_since_clear = tested

    def _write(self) -> None:
        """Persist (the caller holds the lock); a failed write is logged, never raised."""
        if self.path is None:
            return
        data = {"version": _FILE_VERSION, "seq": self._seq,
                "tested_since_clear": self._tested_since_clear,
                "records": [e.to_json(k) for k, e in self._entries.items()]}
        try:
            atomic_text(self.path, json.dumps(data, indent=1, allow_nan=False,
                                              default=str) + "\n")
            self.writes += 1
            self.write_error = None
        except (OSError, ValueError) as exc:
            self.write_error = (write_failure(self.path, exc) if isinstance(exc, OSError)
                                else f"{self.path}: {exc}")
            log.warning("fault memory not written: %s", self.write_error)

    def flush(self) -> None:
        """Write the memory now (the last times of present DTCs are written only here and
        at a change)."""
        with self._lock:
            self._write()

    # ------------------------------------------------------------------ feeding
    def update(self, active_keys: frozenset[str], t_s: float,
               snapshot: Mapping[str, float | str]) -> bool:
        """The faults present at time ``t_s`` [s] (keys of the table; others are counted in
        :attr:`unknown_keys` and ignored). A DTC that becomes active counts an occurrence and
        stores ``snapshot`` as its freeze frame (time, state, omega, omega_d, p1, p2,
        reason; non-finite values left out); one that is no longer present heals after
        ``heal_s``. True if a DTC appeared, healed or its status changed."""
        with self._lock:
            # written: a first test, an occurrence, a heal; a present DTC that stops and
            # starts again while healing only changes its status byte (written at the next)
            write = not (self._tested_since_clear and self._tested_this_cycle)
            changed = write
            self._tested_since_clear = self._tested_this_cycle = True
            frame = {k: v for k, v in snapshot.items()  # (JSON has no NaN: left out)
                     if isinstance(v, str) or math.isfinite(v)}
            self.unknown_keys.update(k for k in active_keys if k not in self._defs)
            for key in [k for k in self._defs if k in active_keys]:  # (the table's order)
                e = self._entries.get(key)
                if e is None:
                    e = self._new_entry(key)
                    if e is None:
                        continue
                if not e.active:
                    e.occurrences = min(e.occurrences + 1, OC_MAX)
                    self._seq += 1
                    e.seq = self._seq
                    e.snapshot = frame
                    if not e.first_snapshot:
                        e.first_snapshot, e.first_t_s = frame, t_s
                    e.active = True
                    write = True
                if not e.present or not e.failed_this_cycle:
                    changed = True
                e.present = e.failed_this_cycle = True
                e.last_t_s = t_s
            for key, e in self._entries.items():
                if e.present and key not in active_keys:
                    e.present = False
                    e.gone_t_s = t_s
                    changed = True
                if e.active and not e.present and t_s - e.gone_t_s >= self.heal_s:
                    e.active = False
                    write = True
            if write:
                self._write()
            return changed or write

    def _new_entry(self, key: str) -> _Entry | None:
        if len(self._entries) >= self.max_records:
            idle = [(e.seq, k) for k, e in self._entries.items() if not e.active]
            if not idle:
                self.dropped += 1
                return None
            del self._entries[min(idle)[1]]
        e = self._entries[key] = _Entry()
        return e

    def new_operation_cycle(self) -> None:
        """A new operation cycle (each start of the service): nothing is present yet, what
        was active is previously active, the history and occurrence counts stay. A second
        call before any :meth:`update` does nothing (a cycle without a test is none: the
        owner of the memory and its feed may both start one)."""
        with self._lock:
            if self._cycle_begun and not self._tested_this_cycle:
                return
            self._cycle_begun = True
            for e in self._entries.values():
                e.failed_last_cycle = e.failed_this_cycle
                e.failed_this_cycle = e.present = e.active = False
            self._tested_this_cycle = False
            self._write()

    # ------------------------------------------------------------------ clearing
    def clear_previously_active(self) -> None:
        """J1939-73 DM3: forget every DTC that is not active (its count and freeze frames)."""
        with self._lock:
            self._entries = {k: e for k, e in self._entries.items() if e.active}
            self._write()

    def clear_active(self) -> None:
        """J1939-73 DM11: forget the active DTCs whose fault is no longer present (healing);
        those still present stay."""
        with self._lock:
            self._entries = {k: e for k, e in self._entries.items()
                             if not (e.active and not e.present)}
            self._write()

    def clear_all(self) -> None:
        """ISO 14229 ClearDiagnosticInformation (group of all DTCs): forget everything; a
        fault still present is found again at the next :meth:`update` (a new occurrence)."""
        with self._lock:
            self._entries.clear()
            self._tested_since_clear = False
            self._write()

    # ------------------------------------------------------------------ reading
    def _status(self, e: _Entry | None) -> int:
        s = 0
        if not self._tested_since_clear:
            s |= Status.TEST_NOT_COMPLETED_SINCE_LAST_CLEAR
        if not self._tested_this_cycle:
            s |= Status.TEST_NOT_COMPLETED_THIS_OPERATION_CYCLE
        if e is None:
            return s
        if e.present:
            s |= Status.TEST_FAILED
        if e.failed_this_cycle:
            s |= Status.TEST_FAILED_THIS_OPERATION_CYCLE
        if e.failed_this_cycle or e.failed_last_cycle:
            s |= Status.PENDING_DTC
        if e.occurrences:  # confirmed at once: the fault policy has already acted on it
            s |= Status.CONFIRMED_DTC | Status.TEST_FAILED_SINCE_LAST_CLEAR
        if e.active:
            s |= Status.WARNING_INDICATOR_REQUESTED
        return s

    def _record(self, key: str, e: _Entry) -> DtcRecord:
        return DtcRecord(self._defs[key], e.occurrences, e.first_t_s, e.last_t_s,
                         self._status(e), dict(e.snapshot), dict(e.first_snapshot),
                         e.present, e.active)

    def _sorted(self, keep: bool) -> list[DtcRecord]:
        with self._lock:
            return [self._record(k, e) for k, e in
                    sorted(self._entries.items(), key=lambda ke: ke[1].seq)
                    if e.active is keep and e.occurrences]

    def active(self) -> list[DtcRecord]:
        """The DM1 DTCs (present, or healing), oldest occurrence first."""
        return self._sorted(True)

    def previously_active(self) -> list[DtcRecord]:
        """The DM2 DTCs (occurred since the last clear, not active now), oldest first."""
        return self._sorted(False)

    def records(self) -> list[DtcRecord]:
        """Every record (active and previously active), oldest occurrence first."""
        with self._lock:
            return [self._record(k, e) for k, e in
                    sorted(self._entries.items(), key=lambda ke: ke[1].seq)]

    def record(self, key: str) -> DtcRecord | None:
        """The record of DTC ``key``, or None when it has none."""
        with self._lock:
            e = self._entries.get(key)
            return self._record(key, e) if e is not None else None

    def status(self, key: str) -> int:
        """The ISO 14229 status byte of DTC ``key`` (also of one without a record)."""
        if key not in self._defs:
            raise KeyError(f"no DTC {key!r} in the table")
        with self._lock:
            return self._status(self._entries.get(key))

    @property
    def table(self) -> tuple[DtcDef, ...]:
        """The DTCs this memory may hold."""
        return tuple(self._defs.values())

"""``hil dashboard --replay``: play a JSON Lines recording into the hub, no Zenoh needed.

The file is what ``hil telemetry record --out`` writes: one telemetry record per line (the
controller's events may be in the same file, or in the ``--events`` file that
``hil telemetry record --events`` writes). :func:`load_replay` reads and checks it (errors
name the file and line and say what was expected); :class:`ReplayPlayer` feeds the records to
a :class:`~hil.dashboard.hub.Hub` on a thread, paced by their ``t_mono`` at ``speed`` times
real time, or stepping a given number of records or seconds at a time. Events are fed in wall
time order just before the first record made after them, so the hub places them where they
happened. With ``wait_for_page`` (``hil dashboard --replay``'s default) the playback starts
when the first page connects (:meth:`ReplayPlayer.page_connected`), not when the command
starts: a page opened late sees the replay from its start, not its end.
"""

from __future__ import annotations

import bisect
import itertools
import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hil.dashboard.hub import Hub
from hil.telemetry.record import is_machine_id
from hil.telemetry.wire import RECORD_KEYS, TelemetryToolError, is_record, read_jsonl

#: playback speeds the page offers (any positive speed works from the command line)
SPEEDS = (1.0, 10.0)
#: the longest the player sleeps before it looks at its controls again [s]
MAX_SLEEP_S = 0.05
#: at most this many records are fed in one go (the rest follows at once, lock released)
FEED_CHUNK = 500


class ReplayError(TelemetryToolError):
    """The replay file cannot be played (says which file, which line and what to do)."""


def machine_id_for(path: Path) -> str:
    """A machine id from a file name (``run-7.jsonl`` -> ``run-7``): every character the
    machine id rule refuses becomes ``_``, cut to the rule's 64 characters."""
    stem = Path(path).stem or "replay"
    return "".join(c if is_machine_id(c) else "_" for c in stem)[:64]


def is_event(obj: Mapping[str, Any]) -> bool:
    """True for a controller event (it has a ``kind``; docs/telemetry.schema.json)."""
    return isinstance(obj.get("kind"), str)


@dataclass
class Recording:
    """A recording, checked: its records in file order and its events in wall time order."""

    path: Path
    machine_id: str
    records: list[dict[str, Any]]
    events: list[dict[str, Any]] = field(default_factory=list)
    skipped: int = 0  #: JSON objects that were neither a usable record nor an event

    @property
    def duration_s(self) -> float:
        """``t_mono`` of the last record minus the first [s]."""
        return float(self.records[-1]["t_mono"]) - float(self.records[0]["t_mono"])


def _finite(v: Any) -> bool:
    return (isinstance(v, (int, float)) and not isinstance(v, bool)
            and math.isfinite(float(v)))


def load_replay(path: Path, events_path: Path | None = None,
                machine_id: str | None = None) -> Recording:
    """Read a recording (and optionally its events file); raise :class:`ReplayError` with
    one clear line when it cannot be played."""
    path = Path(path)
    if path.is_dir():
        raise ReplayError(f"{path}: is a folder; --replay wants the JSON Lines file written "
                          "by hil telemetry record --out FILE")
    try:
        objects = read_jsonl(path)
    except TelemetryToolError as exc:
        raise ReplayError(str(exc)) from None
    records: list[dict[str, Any]] = []
    events: list[dict[str, Any]] = []
    skipped = 0
    for obj in objects:
        if is_record(obj) and _finite(obj.get("t_mono")) and isinstance(obj.get("seq"), int):
            records.append(obj)
        elif is_event(obj):
            events.append(obj)
        else:
            skipped += 1
    if events_path is not None:
        try:
            extra = read_jsonl(Path(events_path))
        except TelemetryToolError as exc:
            raise ReplayError(str(exc)) from None
        bad = [o for o in extra if not is_event(o)]
        if bad:
            raise ReplayError(f"{events_path}: {len(bad)} of {len(extra)} JSON objects are no "
                              "event (an event has a 'kind'); is this the file written by "
                              "hil telemetry record --events?")
        events.extend(extra)
    if not records:
        what = f"{len(objects)} JSON object(s) but" if objects else "empty:"
        raise ReplayError(
            f"{path}: {what} no telemetry record (a record has the fields "
            f"{', '.join(RECORD_KEYS)} with a numeric t_mono); record one with "
            "hil telemetry record --connect tcp/127.0.0.1:7447 --out run.jsonl")
    events.sort(key=lambda e: float(e["t_wall"]) if _finite(e.get("t_wall")) else -math.inf)
    return Recording(path, machine_id or machine_id_for(path), records, events, skipped)


class ReplayPlayer:
    """Feeds a :class:`Recording` into a hub on its own thread (see the module doc).

    Controls (thread-safe, the web page calls them): :meth:`play`, :meth:`pause`,
    :meth:`set_speed`, :meth:`step`, :meth:`restart`. ``clock`` is the pacing clock [s].
    ``wait_for_page``: hold still until :meth:`page_connected` (the server calls it for every
    page; the first one starts the playback, unless ``paused``).
    """

    def __init__(self, hub: Hub, recording: Recording, *, speed: float = 1.0,
                 paused: bool = False, clock: Callable[[], float] = time.monotonic,
                 wait_for_page: bool = False) -> None:
        if not speed > 0 or not math.isfinite(speed):
            raise ValueError("speed must be a positive number")
        self.hub = hub
        self.rec = recording
        self.speed = float(speed)
        self._clock = clock
        self._cond = threading.Condition()
        self._stop = False
        self._thread: threading.Thread | None = None
        self._t0 = float(recording.records[0]["t_mono"])
        self._times = [float(r["t_mono"]) - self._t0 for r in recording.records]
        # events go in just before the first record with a t_wall at or after theirs
        walls = [float(r["t_wall"]) if _finite(r.get("t_wall")) else -math.inf
                 for r in recording.records]
        self._events_before: dict[int, list[dict[str, Any]]] = {}
        self._events_after: list[dict[str, Any]] = []
        monotonic_walls = all(a <= b for a, b in itertools.pairwise(walls))
        for ev in recording.events:
            w = float(ev["t_wall"]) if _finite(ev.get("t_wall")) else -math.inf
            i = bisect.bisect_left(walls, w) if monotonic_walls else 0
            if i >= len(walls):
                self._events_after.append(ev)
            else:
                self._events_before.setdefault(i, []).append(ev)
        self._idx = 0  #: next record to feed
        #: no page has connected yet: the playback starts when the first one does
        self._waiting = wait_for_page and not paused
        self._playing = not paused and not self._waiting
        self._anchor_x = 0.0  #: data time [s] at ...
        self._anchor_clock = clock()  #: ... this pacing clock reading
        self._publish_info()

    # -- controls ----------------------------------------------------------------------------

    def play(self) -> None:
        with self._cond:
            self._waiting = False
            if self._idx >= len(self._times):
                self._restart_locked()
            self._playing = True
            self._anchor()
            self._cond.notify_all()
        self._publish_info()

    def page_connected(self) -> None:
        """A page connected: the first one starts a replay that waits for it (from its
        first record); later ones change nothing."""
        with self._cond:
            if not self._waiting:
                return
            self._waiting = False
        self.play()

    def pause(self) -> None:
        with self._cond:
            self._waiting = False  # a control from the page counts as its connection
            self._playing = False
            self._cond.notify_all()
        self._publish_info()

    def set_speed(self, speed: float) -> None:
        if not speed > 0 or not math.isfinite(speed):
            raise ValueError("speed must be a positive number")
        with self._cond:
            if self._playing:  # go on from where the data is now, at the new pace
                now = self._clock()
                self._anchor_x += (now - self._anchor_clock) * self.speed
                self._anchor_clock = now
            self.speed = float(speed)
            self._cond.notify_all()
        self._publish_info()

    def step(self, records: int = 0, seconds: float = 0.0) -> int:
        """Pause and feed ``records`` records, or the records of the next ``seconds`` of data
        time; returns how many were fed."""
        with self._cond:
            self._playing = False
            n = len(self._times)
            if self._idx >= n:
                end = n
            elif seconds > 0:
                end = bisect.bisect_right(self._times, self._times[self._idx] + seconds)
                end = max(end, self._idx + 1)
            else:
                end = min(n, self._idx + max(1, int(records)))
            fed = self._feed_until(end)
        self._publish_info()
        return fed

    def restart(self) -> None:
        """Back to the first record (the page's data starts over)."""
        with self._cond:
            self._restart_locked()
            self._anchor()
            self._cond.notify_all()
        self._publish_info()

    def control(self, msg: Mapping[str, Any]) -> None:
        """One control message from the page: ``{"action": "play"|"pause"|"speed"|"step"|
        "restart", "speed": x, "records": n, "seconds": s}``."""
        action = msg.get("action")
        if action == "play":
            self.play()
        elif action == "pause":
            self.pause()
        elif action == "speed" and _finite(msg.get("speed")) and float(msg["speed"]) > 0:
            self.set_speed(min(float(msg["speed"]), 1000.0))
        elif action == "step":
            recs = msg.get("records")
            secs = msg.get("seconds")
            self.step(records=int(recs) if _finite(recs) else 0,
                      seconds=float(secs) if _finite(secs) else 0.0)
        elif action == "restart":
            self.restart()

    # -- state -------------------------------------------------------------------------------

    @property
    def position(self) -> int:
        """Records fed so far."""
        return self._idx

    @property
    def finished(self) -> bool:
        return self._idx >= len(self._times)

    def info(self) -> dict[str, Any]:
        with self._cond:
            n = len(self._times)
            x = self._times[self._idx - 1] if self._idx else 0.0
            return {"mode": "replay", "file": str(self.rec.path), "machine": self.rec.machine_id,
                    "records": n, "position": self._idx, "x": x,
                    "duration_s": self._times[-1], "speed": self.speed,
                    "playing": self._playing and self._idx < n, "finished": self._idx >= n,
                    "waiting_for_page": self._waiting,
                    "events": len(self.rec.events), "skipped": self.rec.skipped}

    def _publish_info(self) -> None:
        self.hub.set_source_info(self.info())

    # -- thread ------------------------------------------------------------------------------

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="dashboard-replay", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def _anchor(self) -> None:
        self._anchor_x = self._times[self._idx] if self._idx < len(self._times) else 0.0
        self._anchor_clock = self._clock()

    def _restart_locked(self) -> None:
        self._idx = 0
        self.hub.reset_machine(self.rec.machine_id)

    def _feed_until(self, end: int) -> int:
        """Feed records ``[idx, end)`` with their events (condition held)."""
        start = self._idx
        mid = self.rec.machine_id
        for i in range(start, end):
            for ev in self._events_before.get(i, ()):
                self.hub.add_event(mid, ev)
            self.hub.add_record(mid, self.rec.records[i])
        self._idx = end
        if end >= len(self._times) and start < end:
            for ev in self._events_after:
                self.hub.add_event(mid, ev)
        return end - start

    def advance(self) -> float | None:
        """Feed what is due by now (playing); the time to wait before the next record [s],
        or None when paused, stopped or at the end. The thread calls it in a loop."""
        with self._cond:
            n = len(self._times)
            if self._stop or not self._playing:
                return None
            if self._idx >= n:
                self._playing = False  # reached the end
                ended = True
            else:
                target = self._anchor_x + (self._clock() - self._anchor_clock) * self.speed
                end = bisect.bisect_right(self._times, target, lo=self._idx)
                self._feed_until(min(end, self._idx + FEED_CHUNK))
                if self._idx < n:
                    return max(self._times[self._idx] - target, 0.0) / self.speed
                return 0.0
        if ended:
            self._publish_info()
        return None

    def _run(self) -> None:
        last_info = 0.0
        while True:
            wait = self.advance()
            with self._cond:
                if self._stop:
                    return
                self._cond.wait(0.2 if wait is None else min(wait, MAX_SLEEP_S))
                playing = self._playing
            now = self._clock()
            if playing and now - last_info >= 0.25:
                last_info = now
                self._publish_info()

"""A python-can bus wrapper that records every frame received and sent through it into a
standard CAN log file, off the caller's thread: ``LoggingBus(bus, "run.blf")``.

The controller service drains its bus on the 200 Hz tick thread (no :class:`can.Notifier`),
so a logger cannot listen beside it. The wrapper's :meth:`~LoggingBus.send` and
:meth:`~LoggingBus.recv` do what the inner bus does and then only append ``(time, frame,
direction)`` to a bounded :class:`collections.deque` (no I/O, no lock, well under a
microsecond); a writer thread wakes every :data:`WRITE_PERIOD_S` and hands the frames to
python-can's own :class:`can.Logger`, which picks the format by the file's suffix:

======== ================================================================ =============
suffix   format                                                           python-can
======== ================================================================ =============
``.blf`` Vector binary logging format (compressed; CANalyzer, CANoe)       BLFWriter
``.asc`` Vector ASCII                                                      ASCWriter
``.log`` SocketCAN ``candump -L`` (can-utils ``canplayer`` reads it)       CanutilsLogWriter
``.trc`` PEAK PCAN-View trace                                              TRCWriter
``.csv`` python-can's CSV                                                  CSVWriter
``.mf4`` ASAM MDF 4 (needs the ``asammdf`` package: ``pip install          MF4Writer
         'swing-hil[mf4]'``)
======== ================================================================ =============

Every format keeps the identifier, the frame format, the data and (except CSV and the
candump format) the direction (``Rx`` for frames the process received, ``Tx`` for those it
sent). Frames are logged in the order the process *read* or *sent* them, so a controller's log
shows exactly what each tick saw (the basis of ``hil replay``).

Timestamps [s]: with a ``clock`` (a lockstep run's virtual clock) every frame is stamped
``epoch + clock()``, ``epoch`` being the wall time when the wrapper was made (so the file's
date is real and the spacing is the virtual time's); without one, a received frame keeps its
receive timestamp where the interface gives one within :data:`MAX_SKEW_S` of the wall clock
(SocketCAN: the kernel's), and everything else is stamped with ``time.time()`` when it passed
through the wrapper.

A full queue (the disk cannot keep up) drops the newest frames and counts them
(:attr:`LoggingBus.dropped`), never blocking the caller. :meth:`shutdown` (the commands call it
in their ``finally`` blocks, so SIGTERM/SIGINT close the file cleanly) writes what is queued,
finalises the file and shuts the inner bus down.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can

from hil.common.outputs import keep_whole_lines
from hil.common.pythoncan import enable_mf4

log = logging.getLogger("hil.can.logtap")

#: file suffix -> what it is (the formats python-can's Logger and LogReader both know)
FORMATS: dict[str, str] = {
    ".blf": "Vector BLF", ".asc": "Vector ASCII", ".log": "candump -L (can-utils)",
    ".trc": "PEAK trace", ".csv": "python-can CSV", ".mf4": "ASAM MDF 4",
}
#: the formats that are lines of text (a write that failed part-way leaves half a line)
TEXT_FORMATS = (".asc", ".log", ".trc", ".csv")
#: how often the writer thread wakes [s]
WRITE_PERIOD_S = 0.05
#: default queue capacity [frames] (~20 s of the swing loop's ~1000 frames/s)
DEFAULT_QUEUE_FRAMES = 20_000
#: a received frame's own timestamp is kept when it is this close to the wall clock [s]
MAX_SKEW_S = 1.0


class LogTapError(ValueError):
    """The CAN log file cannot be written (message names the file and what to do)."""

    user_error = True


def check_log_path(path: Path | str, what: str = "--log") -> Path:
    """``path`` if its suffix is a known format (and MF4's package is there), else a
    :class:`LogTapError` naming the option and the allowed suffixes."""
    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in FORMATS:
        allowed = ", ".join(FORMATS)
        raise LogTapError(f"{what} {p}: unknown CAN log format {p.suffix or '(no suffix)'!r}; "
                          f"the suffix picks it: {allowed}")
    if suffix == ".mf4" and not enable_mf4():  # asammdf loads only now (hil/common/pythoncan.py)
        raise LogTapError(f"{what} {p}: MF4 needs the asammdf package: "
                          "pip install 'swing-hil[mf4]' (or pip install asammdf), or log to "
                          ".blf instead")
    return p


def open_logger(path: Path | str, what: str = "--log") -> Any:
    """python-can's writer for ``path`` (by suffix); errors are one line naming the file."""
    p = check_log_path(path, what)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        return can.Logger(str(p))
    except OSError as exc:
        raise LogTapError(f"{what} {p}: cannot write: {exc.strerror or exc}") from None
    except (ValueError, ImportError) as exc:
        raise LogTapError(f"{what} {p}: {exc}") from None


#: how much of a text log's end is read to check that it is complete [bytes]
_TAIL_BYTES = 4096


def log_defect(path: Path | str) -> str | None:
    """What makes the CAN log ``path`` incomplete, as far as its format can tell, or None.

    Per format: an empty file; a BLF whose header gives another file size than the file has
    (cut short, or never finalised because its writer was killed: python-can writes the size
    when it closes the file); an ASC without its closing ``End TriggerBlock`` line; a
    candump, CSV or PEAK text log whose last line is cut (no final newline). MF4 is left to
    asammdf's reader. A log cut exactly at a line end is not detectable from the file alone
    (``hil replay`` also requires the controller's stop command at the end)."""
    p = Path(path)
    try:
        size = p.stat().st_size
        if size == 0:
            return "empty file (0 bytes)"
        suffix = p.suffix.lower()
        with p.open("rb") as fh:
            if suffix == ".blf":
                from can.io.blf import FILE_HEADER_SIZE, FILE_HEADER_STRUCT

                head = fh.read(FILE_HEADER_STRUCT.size)
                if len(head) < FILE_HEADER_STRUCT.size or head[:4] != b"LOGG":
                    return (f"not a BLF file (no complete 'LOGG' header in its {size} "
                            "bytes)")
                declared = int(FILE_HEADER_STRUCT.unpack(head)[10])  # the file size field
                if declared == FILE_HEADER_SIZE and size > declared:
                    return (f"not finalised: the header was never updated ({size} bytes, "
                            "the header counts none of them), so the writer was stopped "
                            "before it closed the file (killed?) and the end may be missing")
                if declared != size:
                    return (f"truncated or damaged: the BLF header says {declared} bytes, "
                            f"the file has {size}")
                return None
            if suffix not in (".asc", ".log", ".csv", ".trc"):
                return None
            fh.seek(max(0, size - _TAIL_BYTES))
            tail = fh.read()
    except OSError as exc:
        return f"cannot read ({exc.strerror or exc})"
    if not tail.endswith(b"\n"):
        return "truncated: its last line is cut short (no final newline)"
    if suffix == ".asc":
        lines = [x.strip() for x in tail.splitlines() if x.strip()]
        if not lines or lines[-1].lower() != b"end triggerblock":
            return "truncated: no closing 'End TriggerBlock' line (the end of the log is missing)"
    return None


def open_reader(path: Path | str, what: str = "LOG", *, complete: bool = False) -> Any:
    """python-can's reader for ``path`` (by suffix); errors are one line naming the file.

    With ``complete`` a log that :func:`log_defect` finds incomplete is refused too."""
    p = Path(path)
    if not p.is_file():
        raise LogTapError(f"{what} {p}: no such file")
    check_log_path(p, what)
    if p.stat().st_size == 0:
        raise LogTapError(f"{what} {p}: empty file (0 bytes): not a CAN log")
    if complete:
        defect = log_defect(p)
        if defect is not None:
            raise LogTapError(f"{what} {p}: {defect}")
    try:
        return can.LogReader(str(p))
    except Exception as exc:  # noqa: BLE001 - python-can's readers raise struct.error,
        # BLFParseError (not ValueErrors) and more on a file of another format
        raise LogTapError(f"{what} {p}: cannot read it as {FORMATS[p.suffix.lower()]}: "
                          f"{exc or type(exc).__name__}") from None


def frames_in_log(path: Path | str) -> int:
    """The frames python-can reads from CAN log ``path`` up to its first unreadable part
    (0 when none is readable)."""
    n = 0
    try:
        for _ in can.LogReader(str(path)):
            n += 1
    except Exception:  # noqa: BLE001 - a damaged end (struct.error, zlib.error, ...) ends it
        log.debug("CAN log %s: unreadable after %d frames", path, n)
    return n


class LoggingBus(can.BusABC):
    """Wraps ``bus``; every frame it receives or sends is logged to ``path`` (module doc).

    Args:
        bus: the bus to wrap (shut down with the wrapper).
        path: the log file; its suffix picks the format (:data:`FORMATS`).
        clock: a virtual clock's ``now`` [s] for lockstep runs (see the module doc), or
            None for wall time.
        queue_frames: capacity of the queue between the caller and the writer [frames].
        channel: the channel name written into the log (default: the inner bus's).
    """

    def __init__(self, bus: can.BusABC, path: Path | str, *,
                 clock: Callable[[], float] | None = None,
                 queue_frames: int = DEFAULT_QUEUE_FRAMES, channel: str | None = None,
                 **kwargs: Any) -> None:
        if queue_frames < 1:
            raise ValueError("queue_frames must be >= 1")
        self.bus = bus
        self.path = Path(path)
        self._writer = open_logger(self.path)
        self._clock = clock
        self._epoch = time.time()
        self.queue_frames = queue_frames
        self.log_channel = channel or str(getattr(bus, "channel", "") or "can0")
        self._queue: collections.deque[tuple[float, can.Message, bool]] = collections.deque()
        #: frames written to the file; after a failed write, the frames the file really
        #: holds (read back when it is closed: what the writer had buffered is lost)
        self.logged = 0
        self.dropped = 0  #: frames not logged because the queue was full
        self.errors = 0  #: write attempts that failed (the first one ends the writing)
        #: frames handed to the log but not in its file (the writer failed: a full disk)
        self.unwritten = 0
        #: why the log could not be written, one line naming the file (None: no failure)
        self.error: str | None = None
        self._wake = threading.Event()
        self._closing = False
        self._closed = False
        self.channel_info = f"logging to {self.path} on {getattr(bus, 'channel_info', bus)}"
        super().__init__(channel=self.log_channel, **kwargs)
        self._thread = threading.Thread(target=self._run, name="can-log-writer", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ caller side
    def _stamp(self, msg: can.Message, rx: bool) -> float:
        if self._clock is not None:
            return self._epoch + self._clock()
        now = time.time()
        ts = msg.timestamp
        if rx and ts and abs(now - ts) <= MAX_SKEW_S:
            return float(ts)
        return now

    def _append(self, msg: can.Message, rx: bool) -> None:
        if self._closing or len(self._queue) >= self.queue_frames:
            self.dropped += 1
            return
        self._queue.append((self._stamp(msg, rx), msg, rx))

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send on the inner bus, then queue the frame for the log (only if it was sent)."""
        self.bus.send(msg, timeout)
        self._append(msg, False)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        msg = self.bus.recv(timeout)
        if msg is not None:
            self._append(msg, True)
        return msg, False

    def fileno(self) -> int:
        return self.bus.fileno()

    @property
    def queued(self) -> int:
        """Frames waiting for the writer."""
        return len(self._queue)

    # ------------------------------------------------------------------ writer thread
    def _write_pending(self) -> None:
        q = self._queue
        while q:
            t, msg, rx = q.popleft()
            if self.error is not None:  # the writer failed: no frame is written after it
                self.unwritten += 1
                continue
            out = can.Message(
                timestamp=t, arbitration_id=msg.arbitration_id,
                is_extended_id=msg.is_extended_id, is_remote_frame=msg.is_remote_frame,
                is_error_frame=msg.is_error_frame, dlc=msg.dlc, data=bytes(msg.data or b""),
                is_fd=msg.is_fd, bitrate_switch=msg.bitrate_switch,
                error_state_indicator=msg.error_state_indicator, is_rx=rx,
                channel=self.log_channel, check=False)
            try:
                self._writer.on_message_received(out)
                self.logged += 1
            except Exception as exc:  # noqa: BLE001 - a full disk must not kill the loop
                # a writer that failed once has a buffer and a file in an unknown state:
                # writing on would only add frames after a gap, or damage the file further
                self._failed(exc)
                self.unwritten += 1

    def _failed(self, exc: BaseException) -> None:
        self.errors += 1
        if self.error is None:
            why = (exc.strerror if isinstance(exc, OSError) and exc.strerror
                   else str(exc) or type(exc).__name__)
            self.error = f"CAN log {self.path}: writing failed: {why}"
            log.warning("%s; no more frames are written to it", self.error)

    def _run(self) -> None:
        while not self._closing:
            self._wake.wait(WRITE_PERIOD_S)
            self._write_pending()
        self._write_pending()

    def flush(self) -> None:
        """Write what is queued now (from any thread; for tests and tools)."""
        deadline = time.monotonic() + 5.0
        while self._queue and time.monotonic() < deadline:
            self._wake.set()
            time.sleep(0.005)
            self._wake.clear()

    def close_log(self) -> None:
        """Write every queued frame and finalise the file (idempotent)."""
        if self._closed:
            return
        self._closing = True
        self._wake.set()
        self._thread.join(timeout=30.0)
        try:
            self._writer.stop()
        except Exception as exc:  # noqa: BLE001 - report, keep shutting down
            self._failed(exc)
            # a stop() that failed leaves its file open: close it now (its buffer goes to
            # the disk if it can), so the count below is what the file holds for good
            fh = getattr(self._writer, "file", None)
            if fh is not None:
                with contextlib.suppress(Exception):
                    fh.close()
        self._closed = True
        if self.error is None:
            log.info("CAN log %s: %d frames written, %d dropped (queue full)",
                     self.path, self.logged, self.dropped)
            return
        # the frames the writer took are not all in the file (its buffer was lost): count
        # what really is there
        handed = self.logged
        if self.path.suffix.lower() in TEXT_FORMATS:
            with contextlib.suppress(OSError):  # a line cut part-way is not a frame
                keep_whole_lines(self.path)
        self.logged = frames_in_log(self.path)
        self.unwritten += max(0, handed - self.logged)
        self.error += (f"; the file holds the first {self.logged} frames, {self.unwritten} "
                       f"were not written")
        log.error("%s, %d dropped (queue full)", self.error, self.dropped)

    def shutdown(self) -> None:
        """Close the log (everything queued is written), then shut the inner bus down."""
        if self._is_shutdown:
            return
        try:
            self.close_log()
        finally:
            self.bus.shutdown()
            super().shutdown()

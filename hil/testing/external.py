"""A rig whose controller is not ours to look into: mode ``external`` (docs/testing.md).

The controller is whatever answers on the rig's bus (a real ECU, or a ``hil controller``
process on the same channel); the rig runs only the plant emulator, in real time in its own
process, and observes what any tester on the bus can:

- the plant's truth (the emulator's ``truth.csv``) and every frame on the bus (a listen-only
  member, :class:`hil.testing.tap.BusMonitor`), both on the monotonic clock the processes on
  one machine share, mapped to the plant's time through the truth rows;
- the controller's state, fault bits and reject counters from its CTRL_STATUS (DBC), held
  between frames (it is sent every 50 ms and on change);
- its fault memory through UDS (ISO 14229 ReadDTCInformation 0x02 over ISO-TP, with udsoncan
  and can-isotp as the diagnostic tools use them, docs/spec/uds.md), read every
  :data:`DTC_POLL_S` during the run by :class:`DtcPoller`.

What the bus does not carry (the controller's internal signals: e_w, omega_d, its tick
timing) is not in the series; asking for it is a :class:`~hil.testing.rig.RigError` naming
the mode.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

__all__ = ["DtcPoller", "status_events", "status_rejects", "status_series"]

#: the controller's diagnostic address (docs/spec/uds.md: 0x21, its J1939 address)
ECU_ADDRESS = 0x21
#: the tester's address (J1939-81 / ISO 14229: 0xF1, the off-board diagnostic tool)
TESTER_ADDRESS = 0xF1
#: ReadDTCInformation's DTCStatusMask asking for every DTC the server supports (ISO 14229-1
#: D.2)
DTC_MASK_ALL = 0xFF
#: ClearDiagnosticInformation's groupOfDTC "all groups" (ISO 14229-1 11.2)
GROUP_ALL_DTCS = 0xFFFFFF
#: how often the poller reads the fault memory during a run [s]: the resolution of the DTCs'
#: times, and well below the server's request rate limit (hil/configs/service.toml
#: max_requests_per_s, 50 per s)
DTC_POLL_S = 0.05
#: how long the tester waits for each UDS response [s] (a loaded host answers late)
UDS_TIMEOUT_S = 2.0
#: how long the poller waits for the controller to see fresh inputs before it clears the
#: fault memory anyway [s]
FRESH_WAIT_S = 5.0
#: once the controller sees fresh inputs, this long before the fault memory is cleared [s]:
#: the memory follows the inputs at its feed's pace (hil/diag/feed.py poll_s, 0.1 s), so the
#: stale DTCs of the time before the plant ran have gone from "present" by then
CLEAR_SETTLE_S = 0.25

log = logging.getLogger("hil.testing.external")

#: CTRL_STATUS reject counters -> the reject reason each stands for in ``rejects``
STATUS_REJECTS = {"rej_crc": "crc", "rej_counter": "counter", "rej_range": "out_of_range",
                  "rej_length": "length"}


def _fault_bits(values: dict[str, float]) -> list[str]:
    return [k for k, v in values.items() if k.startswith("flt_") and v]


def inputs_fresh(values: dict[str, float]) -> bool:
    """A CTRL_STATUS saying every input is fresh and valid (no stale/invalid bit)."""
    return not any(k.endswith(("_stale", "_invalid")) for k in _fault_bits(values))


def _reason(values: dict[str, float]) -> str:
    """The fault bits in the words of the service's reasons ("SWING_STATE stale")."""
    words = []
    for k in _fault_bits(values):
        name, _, kind = k[4:].rpartition("_")
        if kind in ("stale", "invalid"):
            words.append(f"{name.upper()} {kind}")
        else:
            words.append(k[4:].replace("_", " "))
    return ", ".join(words)


@functools.lru_cache(maxsize=1)
def _database() -> tuple[Any, dict[str, int]]:
    """The shipped DBC parsed by cantools and its frame ids by name, once per process (a
    parse costs about 0.2 s; the poller's thread decodes as the frames come)."""
    from hil.can.codec import Codec
    from hil.can.dbc import load_cantools

    codec = Codec()
    return load_cantools(codec.path), {n: codec.frame_id(n) for n in codec.message_names}


def decode_all(frames: list[tuple[float, int, bool, bytes, str]], message: str
               ) -> list[tuple[float, dict[str, float]]]:
    """``(t, values)`` of every well-formed frame of DBC ``message`` among ``frames``."""
    db, frame_ids = _database()
    fid = frame_ids[message]
    out = []
    for t, i, _ext, data, _d in frames:
        if i != fid:
            continue
        try:
            values = db.decode_message(fid, data, decode_choices=False)
        except Exception:  # noqa: BLE001 - a corrupted frame is not an observation
            continue
        out.append((t, {k: float(v) for k, v in values.items()}))
    return out


def status_series(t_mono: np.ndarray, status: list[tuple[float, dict[str, float]]]
                  ) -> np.ndarray:
    """The controller's state at each truth row (its monotonic time ``t_mono`` [s]): the last
    CTRL_STATUS received at or before it (NaN before the first)."""
    out = np.full(t_mono.shape, np.nan)
    if not status:
        return out
    times = np.array([t for t, _ in status])
    states = np.array([v.get("state", np.nan) for _, v in status])
    idx = np.searchsorted(times, t_mono, side="right") - 1
    ok = idx >= 0
    out[ok] = states[idx[ok]]
    return out


def status_events(status: list[tuple[float, dict[str, float]]], plant_t: Callable[[float], float]
                  ) -> list[tuple[float, str, dict[str, Any]]]:
    """The state changes CTRL_STATUS shows, as the service's ``state`` events (t on the
    plant's clock, the reason from its fault bits)."""
    from hil.can.frames import State

    events: list[tuple[float, str, dict[str, Any]]] = []
    prev: int | None = None
    for t, v in status:
        s = int(v.get("state", -1))
        if s == prev or s not in tuple(State):
            continue
        fields: dict[str, Any] = {"new": State(s).name, "reason": _reason(v)}
        if prev is not None:
            fields["old"] = State(prev).name
        events.append((plant_t(t), "state", fields))
        prev = s
    return events


def status_rejects(status: list[tuple[float, dict[str, float]]]) -> dict[str, int]:
    """The frames the controller rejected during the run: the rise of each CTRL_STATUS
    reject counter from its first frame to its last (the counters saturate: 63 crc,
    counter and range rejects, 15 length rejects since the controller started)."""
    if not status:
        return {}
    first, last = status[0][1], status[-1][1]
    return {reason: max(0, int(last.get(c, 0)) - int(first.get(c, 0)))
            for c, reason in STATUS_REJECTS.items()}


class DtcPoller:
    """The fault memory of the controller at :data:`ECU_ADDRESS`, read over UDS on its own
    thread (udsoncan over can-isotp on a python-can member of the bus): once ``fresh()``
    says the controller sees every input fresh (the plant runs) and
    :data:`CLEAR_SETTLE_S` later, the memory is cleared
    (ClearDiagnosticInformation, so a DTC of an earlier run is not this run's), then read
    every :data:`DTC_POLL_S` until :meth:`close`. :attr:`polls` holds ``(monotonic time
    [s], {DTC number: status byte})``; :attr:`error` the first failure as one line."""

    def __init__(self, interface: str, channel: str, fresh: Callable[[], bool]) -> None:
        self.interface, self.channel = interface, channel
        self.fresh = fresh
        self.polls: list[tuple[float, dict[int, int]]] = []
        self.cleared_at: float | None = None
        self.error: str | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._bus: Any = None
        self._notifier: Any = None
        self._client: Any = None
        #: udsoncan's loggers' own levels while this poller quiets them (given back at close)
        self._log_levels: dict[str, int] = {}

    def start(self) -> None:
        import can
        import isotp
        import udsoncan
        from udsoncan.client import Client
        from udsoncan.connections import PythonIsoTpConnection

        from hil.can.bus import open_bus

        for name in ("UdsClient", "Connection"):  # each failure is ours to report, once
            self._log_levels.setdefault(name, logging.getLogger(name).level)
            logging.getLogger(name).setLevel(logging.CRITICAL)
        address = isotp.Address(isotp.AddressingMode.NormalFixed_29bits,
                                source_address=TESTER_ADDRESS, target_address=ECU_ADDRESS)
        rx = address.get_rx_arbitration_id()
        self._bus = open_bus(self.interface, self.channel,
                             can_filters=[{"can_id": rx, "can_mask": 0x1FFFFFFF,
                                           "extended": True}])
        self._notifier = can.Notifier(self._bus, [])
        stack = isotp.NotifierBasedCanStack(self._bus, self._notifier, address=address)
        cfg = dict(udsoncan.configs.default_client_config)
        cfg.update(request_timeout=UDS_TIMEOUT_S, p2_timeout=UDS_TIMEOUT_S,
                   use_server_timing=False)
        self._client = Client(PythonIsoTpConnection(stack), config=cfg)
        self._client.open()
        self._thread = threading.Thread(target=self._run, name="rig-uds-dtc", daemon=True)
        self._thread.start()

    def _fail(self, what: str, exc: BaseException) -> None:
        from udsoncan.exceptions import NegativeResponseException, TimeoutException

        if isinstance(exc, NegativeResponseException):
            why = f"negative response {exc.response.code_name} (0x{exc.response.code:02X})"
        elif isinstance(exc, TimeoutException):
            why = f"no response within {UDS_TIMEOUT_S:g} s"
        else:
            why = f"{type(exc).__name__}: {exc}"
        self.error = (f"UDS {what} to address 0x{ECU_ADDRESS:02X} on {self.interface} "
                      f"channel {self.channel}: {why}")

    def _run(self) -> None:
        deadline = time.monotonic() + FRESH_WAIT_S
        while not self._stop.is_set() and not self.fresh() and time.monotonic() < deadline:
            self._stop.wait(DTC_POLL_S / 4)
        if self._stop.wait(CLEAR_SETTLE_S):
            return
        try:
            self._client.clear_dtc(GROUP_ALL_DTCS)
            self.cleared_at = time.monotonic()
        except Exception as exc:  # noqa: BLE001 - reported by the rig as one line
            self._fail("ClearDiagnosticInformation", exc)
            return
        while not self._stop.is_set():
            try:
                resp = self._client.get_dtc_by_status_mask(DTC_MASK_ALL)
            except Exception as exc:  # noqa: BLE001 - reported by the rig as one line
                self._fail("ReadDTCInformation 0x02", exc)
                return
            t = time.monotonic()
            self.polls.append((t, {d.id: d.status.get_byte_as_int()
                                   for d in resp.service_data.dtcs}))
            self._stop.wait(DTC_POLL_S)

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=UDS_TIMEOUT_S + 1.0)
        for step in (lambda: self._client.close(), lambda: self._notifier.stop(),
                     lambda: self._bus.shutdown()):
            with contextlib.suppress(Exception):  # closing what may not have opened
                step()
        for name, level in self._log_levels.items():  # the user's session logs as before
            logging.getLogger(name).setLevel(level)
        self._log_levels.clear()

    def dtcs(self, until_mono: float, plant_t: Callable[[float], float]
             ) -> dict[str, dict[str, Any]]:
        """The DTCs active in the polls up to ``until_mono`` (the plant's last row: later
        polls see the plant gone), as the rig's ``dtcs``: active at a poll when its status
        says testFailed (ISO 14229-1 D.2: present then), or when testFailedSinceLastClear
        appears between two polls (present in between, shorter than a poll's period: stamped
        with the poll that saw it). Times are the polls' [s of plant time], so within
        :data:`DTC_POLL_S` of the fault memory's own."""
        from hil.diag.dtc import dtc_table
        from hil.diag.memory import Status

        table = {d.uds_dtc: d for d in dtc_table()}
        out: dict[str, dict[str, Any]] = {}
        since_clear: set[int] = set()
        for t, found in self.polls:
            if t > until_mono:
                break
            for number, status in found.items():
                new = bool(status & Status.TEST_FAILED_SINCE_LAST_CLEAR) and (
                    number not in since_clear)
                if status & Status.TEST_FAILED_SINCE_LAST_CLEAR:
                    since_clear.add(number)
                if not (status & Status.TEST_FAILED or new):
                    continue
                d = table.get(number)
                key = d.key if d is not None else f"0x{number:06X}"
                row = out.setdefault(key, {
                    "key": key, "spn": d.spn if d else None, "fmi": d.fmi if d else None,
                    "uds_dtc": f"0x{number:06X}", "first_t_s": plant_t(t)})
                row["last_t_s"] = plant_t(t)
                row["uds_status"] = f"0x{status:02X}"
        return out

"""The UDS application layer (ISO 14229-1): one request in, at most one response out.

:class:`UdsServer` decodes a request, checks it in the order ISO 14229-1 gives for the
negative responses (service supported 0x11, minimum length 0x13, sub-function supported 0x12,
supported in the active session 0x7E / 0x7F, security 0x33, total length 0x13, conditions
0x22, data 0x31) and answers it from the controller service, the fault memory and the
settings. It holds no thread and does no I/O: :class:`~hil.uds.sidecar.UdsSidecar` runs it on
its own thread over a transport. docs/spec/uds.md has the services, DIDs and routines.
"""

from __future__ import annotations

import logging
import struct
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from hil.can import frames
from hil.service.config import UdsConfig
from hil.service.service import ControllerService
from hil.service.state import State
from hil.uds.dids import DIDS, SNAPSHOT_RECORD, Identity, snapshot_dids
from hil.uds.security import SEED_BYTES, SecurityAccess

__all__ = ["NRC", "SID", "UdsServer"]

log = logging.getLogger("hil.uds")


class SID:
    """Service identifiers (ISO 14229-1, Table 23)."""

    DIAGNOSTIC_SESSION_CONTROL = 0x10
    ECU_RESET = 0x11
    CLEAR_DIAGNOSTIC_INFORMATION = 0x14
    READ_DTC_INFORMATION = 0x19
    READ_DATA_BY_IDENTIFIER = 0x22
    SECURITY_ACCESS = 0x27
    WRITE_DATA_BY_IDENTIFIER = 0x2E
    ROUTINE_CONTROL = 0x31
    TESTER_PRESENT = 0x3E


POSITIVE = 0x40  #: positive response SID = request SID + 0x40
NEGATIVE = 0x7F  #: negative response SID
SUPPRESS_POSITIVE = 0x80  #: suppressPosRspMsgIndicationBit of a sub-function byte


class NRC:
    """Negative response codes (ISO 14229-1, Annex A.1)."""

    SERVICE_NOT_SUPPORTED = 0x11
    SUB_FUNCTION_NOT_SUPPORTED = 0x12
    INCORRECT_MESSAGE_LENGTH = 0x13
    CONDITIONS_NOT_CORRECT = 0x22
    REQUEST_SEQUENCE_ERROR = 0x24
    REQUEST_OUT_OF_RANGE = 0x31
    SECURITY_ACCESS_DENIED = 0x33
    INVALID_KEY = 0x35
    EXCEEDED_NUMBER_OF_ATTEMPTS = 0x36
    REQUIRED_TIME_DELAY_NOT_EXPIRED = 0x37
    RESPONSE_PENDING = 0x78
    SUB_FUNCTION_NOT_SUPPORTED_IN_ACTIVE_SESSION = 0x7E
    SERVICE_NOT_SUPPORTED_IN_ACTIVE_SESSION = 0x7F


#: negative responses a functionally addressed request never gets (ISO 14229-1, "Response
#: behaviour to functionally addressed request messages")
_SUPPRESSED_FUNCTIONAL = {NRC.SERVICE_NOT_SUPPORTED, NRC.SUB_FUNCTION_NOT_SUPPORTED,
                          NRC.REQUEST_OUT_OF_RANGE,
                          NRC.SUB_FUNCTION_NOT_SUPPORTED_IN_ACTIVE_SESSION,
                          NRC.SERVICE_NOT_SUPPORTED_IN_ACTIVE_SESSION}

DEFAULT_SESSION = 0x01
EXTENDED_SESSION = 0x03
HARD_RESET = 0x01
TESTER_PRESENT_ZERO = 0x00
#: ReadDTCInformation sub-functions
REPORT_NUMBER_OF_DTC_BY_STATUS_MASK = 0x01
REPORT_DTC_BY_STATUS_MASK = 0x02
REPORT_DTC_SNAPSHOT_RECORD_BY_DTC_NUMBER = 0x04
ALL_RECORDS = 0xFF  #: DTCSnapshotRecordNumber "all"
DTC_FORMAT_ISO14229_1 = 0x01  #: DTCFormatIdentifier of ISO 14229-1 DTCs
#: the status bits the fault memory keeps (ISO 14229-1, D.2: bits 0..6)
DTC_STATUS_AVAILABILITY = 0x7F
GROUP_ALL_DTCS = 0xFFFFFF  #: ClearDiagnosticInformation groupOfDTC "all groups"
#: RoutineControl sub-functions
START_ROUTINE, STOP_ROUTINE, REQUEST_RESULTS = 0x01, 0x02, 0x03
#: routine identifiers (docs/spec/uds.md, "Routines"; manufacturer range 0x0200..0xDFFF)
RID_HOLD_VALVE_NEUTRAL = 0x0201
RID_SELF_TEST = 0x0202
ROUTINES = {RID_HOLD_VALVE_NEUTRAL: "hold-neutral", RID_SELF_TEST: "self-test"}
#: RoutineStatusRecord of hold-neutral: 1 = holding, 0 = released
#: self-test result byte per input: bit 0 stale or missing, bit 1 invalid, bit 2 rejects
SELF_TEST_STALE, SELF_TEST_INVALID, SELF_TEST_REJECTS = 0x01, 0x02, 0x04
P2_STAR_RESOLUTION_MS = 10  #: P2*server is sent in units of 10 ms (ISO 14229-2)
#: the server's own counters as a DID (docs/spec/uds.md, "Data identifiers")
DID_DIAGNOSTIC_COUNTERS = 0x0103


class FaultMemoryView(Protocol):
    """What the server needs of the fault memory (:class:`hil.diag.memory.FaultMemory`)."""

    def active(self) -> list[Any]: ...

    def previously_active(self) -> list[Any]: ...

    def clear_all(self) -> None: ...


@dataclass
class Counters:
    requests: int = 0
    functional: int = 0
    positive: int = 0
    negative: int = 0
    rate_limited: int = 0  #: requests dropped by the rate limit (no answer)
    response_pending: int = 0  #: 0x78 sent ahead of slow work
    session_timeouts: int = 0  #: S3 expiries back to the default session


class UdsServer:
    """See the module doc. ``memory``: the fault memory (None: no DTC service);
    ``dtc_numbers``: the 3-byte DTCs of the fault table (a snapshot request for another is
    out of range); ``on_reset``: called after the positive ECUReset response left."""

    def __init__(self, service: ControllerService, identity: Identity, cfg: UdsConfig,
                 security: SecurityAccess, memory: FaultMemoryView | None = None,
                 dtc_numbers: Iterable[int] = (),
                 on_reset: Callable[[], None] | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self.service = service
        self.identity = identity
        self.cfg = cfg
        self.security = security
        self.memory = memory
        self.dtc_numbers = frozenset(dtc_numbers)
        self.on_reset = on_reset
        self.reset_requested = False
        self._clock = clock
        self._sleep = sleep
        self.session = DEFAULT_SESSION
        self._last_request = clock()
        self.counters = Counters()
        self._tokens = cfg.max_requests_per_s
        self._tokens_at = clock()
        self.self_test_result: bytes | None = None
        #: the transport's counters (malformed frames by kind, queue drops; the sidecar sets it)
        self.transport_counters: Callable[[], dict[str, int]] = dict
        self._handlers: dict[int, Callable[[bytes, Callable[[bytes], None]], bytes]] = {
            SID.DIAGNOSTIC_SESSION_CONTROL: self._session_control,
            SID.ECU_RESET: self._ecu_reset,
            SID.CLEAR_DIAGNOSTIC_INFORMATION: self._clear_dtc,
            SID.READ_DTC_INFORMATION: self._read_dtc,
            SID.READ_DATA_BY_IDENTIFIER: self._read_did,
            SID.SECURITY_ACCESS: self._security_access,
            SID.WRITE_DATA_BY_IDENTIFIER: self._write_did,
            SID.ROUTINE_CONTROL: self._routine_control,
            SID.TESTER_PRESENT: self._tester_present,
        }

    # -- the session -------------------------------------------------------------------------
    def poll(self) -> None:
        """The S3 timeout: a non-default session without requests for ``s3_server_s``
        returns to the default session (security locked, the neutral hold released)."""
        if (self.session != DEFAULT_SESSION
                and self._clock() - self._last_request > self.cfg.s3_server_s):
            self.counters.session_timeouts += 1
            log.info("UDS: no request for %.1f s: back to the default session",
                     self.cfg.s3_server_s)
            self._to_default()

    def _to_default(self) -> None:
        self.session = DEFAULT_SESSION
        self.security.lock()
        if self.service.hold_neutral.is_set():
            self.service.hold_neutral.clear()
            log.info("UDS: valve neutral hold released (default session)")

    def _rate_ok(self) -> bool:
        now = self._clock()
        rate = self.cfg.max_requests_per_s
        self._tokens = min(rate, self._tokens + (now - self._tokens_at) * rate)
        self._tokens_at = now
        if self._tokens < 1.0:
            return False
        self._tokens -= 1.0
        return True

    # -- one request -------------------------------------------------------------------------
    def handle(self, request: bytes, functional: bool = False,
               pending: Callable[[bytes], None] | None = None) -> bytes | None:
        """The response to ``request`` (None: no response: suppressed, rate-limited or a
        functional request's suppressed negative response). ``pending`` sends a
        responsePending 0x78 ahead of slow work."""
        if not self._rate_ok():
            self.counters.rate_limited += 1
            return None
        self.counters.requests += 1
        self.counters.functional += functional
        self._last_request = self._clock()
        if not request:
            return None
        sid = request[0]
        handler = self._handlers.get(sid)

        def send_pending(data: bytes = b"") -> None:
            if pending is not None:
                self.counters.response_pending += 1
                pending(bytes([NEGATIVE, sid, NRC.RESPONSE_PENDING]))

        try:
            if handler is None:
                raise Negative(NRC.SERVICE_NOT_SUPPORTED)
            response = handler(request, send_pending)
        except Negative as neg:
            if functional and neg.nrc in _SUPPRESSED_FUNCTIONAL:
                return None
            self.counters.negative += 1
            return bytes([NEGATIVE, sid, neg.nrc])
        except Exception:
            log.exception("UDS: request %s failed", request[:8].hex())
            self.counters.negative += 1
            return bytes([NEGATIVE, sid, NRC.CONDITIONS_NOT_CORRECT])
        if response is SUPPRESSED:
            return None
        self.counters.positive += 1
        return response

    # -- services ----------------------------------------------------------------------------
    def _sub(self, req: bytes, length: int | None, supported: Sequence[int]) -> tuple[int, bool]:
        """The sub-function (without the suppress bit) and whether the positive response is
        suppressed; the checks ISO 14229-1 orders: 0x13 (too short), 0x12, 0x13 (length)."""
        if len(req) < 2:
            raise Negative(NRC.INCORRECT_MESSAGE_LENGTH)
        sub = req[1] & ~SUPPRESS_POSITIVE & 0xFF
        if sub not in supported:
            raise Negative(NRC.SUB_FUNCTION_NOT_SUPPORTED)
        if length is not None and len(req) != length:
            raise Negative(NRC.INCORRECT_MESSAGE_LENGTH)
        return sub, bool(req[1] & SUPPRESS_POSITIVE)

    def _session_control(self, req: bytes, _pending: Callable) -> bytes:
        sub, quiet = self._sub(req, 2, (DEFAULT_SESSION, EXTENDED_SESSION))
        if sub == DEFAULT_SESSION:
            self._to_default()
        elif self.session != EXTENDED_SESSION:
            self.session = EXTENDED_SESSION
            self.security.lock()  # a session change locks security (ISO 14229-1, 0x27)
        if quiet:
            return SUPPRESSED
        p2_star = self.cfg.p2_star_server_ms // P2_STAR_RESOLUTION_MS
        return bytes([POSITIVE | SID.DIAGNOSTIC_SESSION_CONTROL, sub]) + struct.pack(
            ">HH", self.cfg.p2_server_ms, p2_star)

    def _tester_present(self, req: bytes, _pending: Callable) -> bytes:
        _sub, quiet = self._sub(req, 2, (TESTER_PRESENT_ZERO,))
        return SUPPRESSED if quiet else bytes([POSITIVE | SID.TESTER_PRESENT, 0x00])

    def _ecu_reset(self, req: bytes, _pending: Callable) -> bytes:
        sub, quiet = self._sub(req, None, (HARD_RESET,))
        if not self.security.unlocked:
            raise Negative(NRC.SECURITY_ACCESS_DENIED)
        if len(req) != 2:
            raise Negative(NRC.INCORRECT_MESSAGE_LENGTH)
        if self.service.state is State.ACTIVE:  # never restart a loop that drives the valve
            raise Negative(NRC.CONDITIONS_NOT_CORRECT)
        self.reset_requested = True
        return SUPPRESSED if quiet else bytes([POSITIVE | SID.ECU_RESET, sub])

    def _read_did(self, req: bytes, _pending: Callable) -> bytes:
        if len(req) < 3 or (len(req) - 1) % 2:
            raise Negative(NRC.INCORRECT_MESSAGE_LENGTH)
        out = bytearray([POSITIVE | SID.READ_DATA_BY_IDENTIFIER])
        for k in range(1, len(req), 2):
            did = int.from_bytes(req[k:k + 2], "big")
            if did == DID_DIAGNOSTIC_COUNTERS:
                out += req[k:k + 2] + self._counters_data()
                continue
            d = DIDS.get(did)
            if d is None:
                raise Negative(NRC.REQUEST_OUT_OF_RANGE)
            out += req[k:k + 2] + d.read(self.service, self.identity)
        return bytes(out)

    def _counters_data(self) -> bytes:
        """DID 0x0103: requests, rate-limited requests, malformed or refused frames, frames
        the full queue dropped (u32 each)."""
        t = self.transport_counters()
        malformed = sum(v for k, v in t.items()
                        if k not in ("send_errors", "queue_dropped", "busy_dropped",
                                     "busy_frames", "frames_rate_dropped"))
        c = self.counters
        return struct.pack(">IIII", *(min(x, 0xFFFFFFFF) for x in (
            c.requests, c.rate_limited + t.get("frames_rate_dropped", 0), malformed,
            t.get("queue_dropped", 0))))

    def _write_did(self, req: bytes, _pending: Callable) -> bytes:
        if len(req) < 4:
            raise Negative(NRC.INCORRECT_MESSAGE_LENGTH)
        did = int.from_bytes(req[1:3], "big")
        d = DIDS.get(did)
        if d is None or d.write is None:
            raise Negative(NRC.REQUEST_OUT_OF_RANGE)
        if d.write_secured and not self.security.unlocked:
            raise Negative(NRC.SECURITY_ACCESS_DENIED)
        nrc = d.write(self.service, bytes(req[3:]))
        if nrc is not None:
            raise Negative(nrc)
        log.info("UDS: wrote DID 0x%04X (%s)", did, d.name)
        return bytes([POSITIVE | SID.WRITE_DATA_BY_IDENTIFIER]) + req[1:3]

    def _security_access(self, req: bytes, _pending: Callable) -> bytes:
        sec = self.security
        level = sec.key_file.level if sec.key_file is not None else 1
        sub, quiet = self._sub(req, None, (level, level + 1))
        if self.session != EXTENDED_SESSION:
            raise Negative(NRC.SERVICE_NOT_SUPPORTED_IN_ACTIVE_SESSION)
        if sec.key_file is None:  # no key file configured: never unlocked
            raise Negative(NRC.CONDITIONS_NOT_CORRECT)
        if sub == level:
            if len(req) != 2:
                raise Negative(NRC.INCORRECT_MESSAGE_LENGTH)
            if sec.delay_active():
                raise Negative(NRC.REQUIRED_TIME_DELAY_NOT_EXPIRED)
            seed = sec.request_seed()
            return SUPPRESSED if quiet else bytes(
                [POSITIVE | SID.SECURITY_ACCESS, sub]) + seed
        if len(req) != 2 + SEED_BYTES:
            raise Negative(NRC.INCORRECT_MESSAGE_LENGTH)
        if not sec.has_seed():
            raise Negative(NRC.REQUEST_SEQUENCE_ERROR)
        verdict = sec.send_key(bytes(req[2:]))
        if verdict == "invalid":
            log.warning("UDS: SecurityAccess: invalid key (%d of %d)", sec.failed,
                        sec.attempts_max)
            raise Negative(NRC.INVALID_KEY)
        if verdict == "exceeded":
            log.warning("UDS: SecurityAccess: %d invalid keys: no seed for %.0f s",
                        sec.attempts_max, sec.delay_s)
            raise Negative(NRC.EXCEEDED_NUMBER_OF_ATTEMPTS)
        log.info("UDS: SecurityAccess level %d unlocked", level)
        return SUPPRESSED if quiet else bytes([POSITIVE | SID.SECURITY_ACCESS, sub])

    # -- the fault memory ----------------------------------------------------------------------
    def _records(self) -> list[Any]:
        if self.memory is None:
            return []
        seen: dict[int, Any] = {}
        for r in [*self.memory.active(), *self.memory.previously_active()]:
            seen.setdefault(int(r.defn.uds_dtc), r)
        return list(seen.values())

    def _read_dtc(self, req: bytes, _pending: Callable) -> bytes:
        sub, _quiet = self._sub(req, None, (REPORT_NUMBER_OF_DTC_BY_STATUS_MASK,
                                           REPORT_DTC_BY_STATUS_MASK,
                                           REPORT_DTC_SNAPSHOT_RECORD_BY_DTC_NUMBER))
        head = bytes([POSITIVE | SID.READ_DTC_INFORMATION, sub])
        if sub in (REPORT_NUMBER_OF_DTC_BY_STATUS_MASK, REPORT_DTC_BY_STATUS_MASK):
            if len(req) != 3:
                raise Negative(NRC.INCORRECT_MESSAGE_LENGTH)
            mask = req[2]
            hits = sorted((int(r.defn.uds_dtc), int(r.uds_status) & DTC_STATUS_AVAILABILITY)
                          for r in self._records())
            hits = [(d, s) for d, s in hits if s & mask]
            if sub == REPORT_NUMBER_OF_DTC_BY_STATUS_MASK:
                return head + bytes([DTC_STATUS_AVAILABILITY, DTC_FORMAT_ISO14229_1]) + \
                    struct.pack(">H", len(hits))
            body = b"".join(d.to_bytes(3, "big") + bytes([s]) for d, s in hits)
            return head + bytes([DTC_STATUS_AVAILABILITY]) + body
        if len(req) != 6:
            raise Negative(NRC.INCORRECT_MESSAGE_LENGTH)
        dtc = int.from_bytes(req[2:5], "big")
        record_no = req[5]
        if record_no not in (SNAPSHOT_RECORD, ALL_RECORDS):
            raise Negative(NRC.REQUEST_OUT_OF_RANGE)
        rec = next((r for r in self._records() if int(r.defn.uds_dtc) == dtc), None)
        if rec is None and dtc not in self.dtc_numbers:
            raise Negative(NRC.REQUEST_OUT_OF_RANGE)
        status = int(rec.uds_status) & DTC_STATUS_AVAILABILITY if rec is not None else 0
        out = bytearray(head + dtc.to_bytes(3, "big") + bytes([status]))
        snap = getattr(rec, "snapshot", None) if rec is not None else None
        if snap:
            pairs = snapshot_dids(snap)
            out += bytes([SNAPSHOT_RECORD, len(pairs)])
            for did, data in pairs:
                out += did.to_bytes(2, "big") + data
        return bytes(out)

    def _clear_dtc(self, req: bytes, _pending: Callable) -> bytes:
        if len(req) != 4:
            raise Negative(NRC.INCORRECT_MESSAGE_LENGTH)
        if int.from_bytes(req[1:4], "big") != GROUP_ALL_DTCS:
            raise Negative(NRC.REQUEST_OUT_OF_RANGE)
        if self.memory is None:
            raise Negative(NRC.CONDITIONS_NOT_CORRECT)
        self.memory.clear_all()
        log.info("UDS: fault memory cleared")
        return bytes([POSITIVE | SID.CLEAR_DIAGNOSTIC_INFORMATION])

    # -- routines ------------------------------------------------------------------------------
    def _routine_control(self, req: bytes, pending: Callable) -> bytes:
        sub, quiet = self._sub(req, None, (START_ROUTINE, STOP_ROUTINE, REQUEST_RESULTS))
        if len(req) < 4:
            raise Negative(NRC.INCORRECT_MESSAGE_LENGTH)
        rid = int.from_bytes(req[2:4], "big")
        if rid not in ROUTINES:
            raise Negative(NRC.REQUEST_OUT_OF_RANGE)
        if len(req) != 4:  # neither routine takes an option record
            raise Negative(NRC.INCORRECT_MESSAGE_LENGTH)
        head = bytes([POSITIVE | SID.ROUTINE_CONTROL, sub]) + req[2:4]
        hold = self.service.hold_neutral
        if rid == RID_HOLD_VALVE_NEUTRAL:
            if self.session != EXTENDED_SESSION:  # held only while a tester keeps a session
                raise Negative(NRC.CONDITIONS_NOT_CORRECT)
            if sub == START_ROUTINE:
                hold.set()
                log.warning("UDS: routine hold-neutral: valve held neutral")
            elif sub == STOP_ROUTINE:
                if not hold.is_set():
                    raise Negative(NRC.REQUEST_SEQUENCE_ERROR)
                hold.clear()
                log.info("UDS: routine hold-neutral released")
            status = bytes([1 if hold.is_set() else 0])
            return SUPPRESSED if quiet else head + status
        # self-test
        if sub == STOP_ROUTINE:
            raise Negative(NRC.SUB_FUNCTION_NOT_SUPPORTED)
        if sub == REQUEST_RESULTS:
            if self.self_test_result is None:
                raise Negative(NRC.REQUEST_SEQUENCE_ERROR)
            return head + self.self_test_result
        if self.cfg.self_test_window_s * 1e3 > self.cfg.p2_server_ms:
            pending()  # the watch takes longer than P2server: responsePending first
        self.self_test_result = self._self_test()
        return SUPPRESSED if quiet else head + self.self_test_result

    def _self_test(self) -> bytes:
        """The quick input checks: over ``self_test_window_s`` each input must stay fresh
        and valid and no frame of it may be rejected. Result: overall (0 pass, 1 fail),
        then one byte per input (frames.INPUTS order) of SELF_TEST_* bits."""
        svc = self.service
        codec, inputs = svc.codec, svc.inputs
        before = {n: sum(codec.rejects[n].values()) for n in frames.INPUTS}
        self._sleep(self.cfg.self_test_window_s)
        now = svc.clock.now()
        stale_s = svc.config.stale_cycles
        out = []
        latest = dict(inputs.latest)
        for n in frames.INPUTS:
            bits = 0
            f = latest.get(n)
            if f is None or now - f.t_rx > stale_s * codec.cycle_time_s(n):
                bits |= SELF_TEST_STALE
            if inputs.invalid[n]:
                bits |= SELF_TEST_INVALID
            if sum(codec.rejects[n].values()) != before[n]:
                bits |= SELF_TEST_REJECTS
            out.append(bits)
        return bytes([1 if any(out) else 0, *out])


class Negative(Exception):  # noqa: N818 - it is a negative response, not an error
    """A negative response with ``nrc``."""

    def __init__(self, nrc: int) -> None:
        super().__init__(f"NRC 0x{nrc:02X}")
        self.nrc = nrc


SUPPRESSED: Any = object()  #: a positive response that is not sent (suppress bit)

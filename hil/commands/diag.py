"""``hil diag``: a diagnostic tester for people (UDS, ISO 14229, over ISO-TP; udsoncan).

``hil diag info`` (identity and state), ``hil diag dtc [--clear]`` (the fault memory with its
freeze frames), ``hil diag read DID``, ``hil diag routine NAME`` (hold-neutral, self-test),
on any python-can interface (the kernel's ISO-TP socket on SocketCAN when it is loaded).
Readable output, or ``--json``. DIDs, routines and addresses: docs/spec/uds.md.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

from hil.commands.args import SECONDS, add_bus_args

#: routine name -> routine identifier (hil.uds.server.ROUTINES)
ROUTINE_IDS = {"hold-neutral": 0x0201, "self-test": 0x0202}
INFO_DIDS = (0xF195, 0xF18C, 0xF190, 0xF1A0, 0xF1A1, 0xF1A2, 0x0100, 0x0101, 0x0102, 0x0103)
EXTENDED_SESSION = 0x03
TESTER_PRESENT_EVERY_S = 2.0  #: well inside the server's S3 (5 s by default, ISO 14229-2)
DTC_MASK_ALL = 0xFF
GROUP_ALL_DTCS = 0xFFFFFF


class DiagError(RuntimeError):
    """A request that failed (one line: the service, the DID and the negative response)."""

    user_error = True


def _address(text: str) -> int:
    try:
        value = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an address 0..253 (e.g. 0x21), got "
                                         f"{text!r}") from None
    if not 0 <= value <= 253:
        raise argparse.ArgumentTypeError(f"expected an address 0..253, got {text!r}")
    return value


def _did(text: str) -> int:
    try:
        value = int(text, 16) if not text.lower().startswith("0x") else int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a DID in hex (e.g. F195 or 0x0110), got "
                                         f"{text!r}") from None
    if not 0 <= value <= 0xFFFF:
        raise argparse.ArgumentTypeError(f"a DID is 16 bits, got {text!r}")
    return value


_address.__name__ = "address"
_did.__name__ = "DID"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("diag", help="diagnostic tester: identity, DTCs, DIDs, routines (UDS)",
                       description="A UDS (ISO 14229) tester over ISO-TP (29-bit normal fixed "
                       "addressing, docs/spec/uds.md) for the controller service: "
                       "hil diag info | dtc [--clear] | read DID | routine NAME.")
    add_bus_args(p)
    p.add_argument("--target", type=_address, default=0x21, metavar="ADDR",
                   help="the controller's address (default 0x21)")
    p.add_argument("--tester", type=_address, default=0xF1, metavar="ADDR",
                   help="this tester's address (default 0xF1)")
    p.add_argument("--timeout", type=SECONDS, default=3.0, metavar="S",
                   help="wait this long for each response (default 3 s)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    what = p.add_subparsers(dest="what", metavar="WHAT", required=True)
    what.add_parser("info", help="software version, machine id, DBC and parameter hashes, "
                    "state, uptime, reject and diagnostic counters")
    d = what.add_parser("dtc", help="the fault memory: every DTC with its status and freeze "
                        "frame")
    d.add_argument("--clear", action="store_true",
                   help="clear the fault memory (ClearDiagnosticInformation, all groups)")
    r = what.add_parser("read", help="read one data identifier")
    r.add_argument("did", type=_did, metavar="DID", help="in hex, e.g. F195 or 0x0110")
    rt = what.add_parser("routine", help="run a routine: hold-neutral (holds the valve "
                         "neutral while this runs; Ctrl-C or --hold-s ends it) or self-test")
    rt.add_argument("name", choices=tuple(ROUTINE_IDS))
    rt.add_argument("--hold-s", type=SECONDS, default=None, metavar="S",
                    help="hold-neutral: release after S seconds (default: at Ctrl-C)")
    p.set_defaults(func=cmd_diag)


class _Raw:
    """A DID codec of udsoncan that hands the rest of the response back as bytes (the
    command decodes it with the server's own table, hil.uds.dids)."""

    def __init__(self) -> None:
        import udsoncan

        class Raw(udsoncan.DidCodec):
            def decode(self, data: bytes) -> bytes:
                return bytes(data)

            def __len__(self) -> int:
                raise udsoncan.DidCodec.ReadAllRemainingData

        self.codec = Raw


@contextmanager
def _client(args: argparse.Namespace) -> Iterator[Any]:
    """A udsoncan client on the bus (the kernel's ISO-TP socket on SocketCAN, else can-isotp
    over python-can)."""
    import isotp
    import udsoncan
    from udsoncan.client import Client
    from udsoncan.connections import IsoTPSocketConnection, PythonIsoTpConnection

    from hil.uds.dids import DIDS, SNAPSHOT_DIDS
    from hil.uds.transport import kernel_isotp_available

    address = isotp.Address(isotp.AddressingMode.NormalFixed_29bits,
                            source_address=args.tester, target_address=args.target)
    cfg = dict(udsoncan.configs.default_client_config)
    raw = _Raw().codec
    cfg["data_identifiers"] = {**dict.fromkeys(DIDS, raw), 0x0103: raw}
    if getattr(args, "did", None) is not None:  # hil diag read: any DID, the server decides
        cfg["data_identifiers"][args.did] = raw
    snap_codecs = {}
    for did, size, _enc, _what in SNAPSHOT_DIDS.values():
        snap_codecs[did] = _fixed(size)
    cfg["data_identifiers"].update(snap_codecs)
    cfg["request_timeout"] = args.timeout
    cfg["p2_timeout"] = args.timeout
    cfg["use_server_timing"] = False  # a loaded gateway may answer later than its P2
    bus = notifier = None
    if args.interface == "socketcan" and kernel_isotp_available():
        conn: Any = IsoTPSocketConnection(args.channel, address)
    else:
        import can

        from hil.can.bus import open_bus
        from hil.can.routes import j1939_id
        from hil.uds.transport import PGN_PHYSICAL, PRIORITY

        rx = j1939_id(PGN_PHYSICAL, args.target, args.tester, PRIORITY)
        bus = open_bus(args.interface, args.channel,
                       can_filters=[{"can_id": rx, "can_mask": 0x1FFFFFFF, "extended": True}])
        notifier = can.Notifier(bus, [])
        conn = PythonIsoTpConnection(isotp.NotifierBasedCanStack(bus, notifier,
                                                                 address=address))
    try:
        with Client(conn, config=cfg) as client:
            yield client
    finally:
        if notifier is not None:
            notifier.stop()
        if bus is not None:
            bus.shutdown()


def _fixed(size: int) -> Any:
    import udsoncan

    class Fixed(udsoncan.DidCodec):
        def decode(self, data: bytes) -> bytes:
            return bytes(data)

        def __len__(self) -> int:
            return size

    return Fixed


def _call(what: str, fn: Callable[[], Any]) -> Any:
    """Run one request; a negative response or silence as one line (DiagError)."""
    from udsoncan.exceptions import NegativeResponseException, TimeoutException

    try:
        return fn()
    except NegativeResponseException as exc:
        r = exc.response
        raise DiagError(f"{what}: negative response {r.code_name} (0x{r.code:02X})") from None
    except TimeoutException:
        raise DiagError(f"{what}: no response: is hil controller running on this bus with "
                        "the server at --target? (docs/spec/uds.md)") from None


def _read(client: Any, did: int) -> Any:
    from hil.uds.dids import decode

    values = _call(f"ReadDataByIdentifier 0x{did:04X}",
                   lambda: client.read_data_by_identifier([did])).service_data.values
    return decode(did, values[did])


#: udsoncan's loggers (its client, its connections)
UDSONCAN_LOGGERS = ("UdsClient", "Connection")


@contextmanager
def _loggers_at(names: tuple[str, ...], level: int) -> Iterator[None]:
    """The loggers ``names`` at ``level`` inside the block, their own levels again after it."""
    loggers = [logging.getLogger(n) for n in names]
    before = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(level)
    try:
        yield
    finally:
        for lg, lvl in zip(loggers, before, strict=True):
            lg.setLevel(lvl)


def cmd_diag(args: argparse.Namespace) -> int:
    from hil.common.logs import setup_logging

    setup_logging(args.log_level if args.log_level != "INFO" else "WARNING")
    quiet = () if args.log_level == "DEBUG" else UDSONCAN_LOGGERS
    # udsoncan logs each failure itself; ours is the one line. Its loggers get their levels
    # back afterwards: a caller running the command in its process keeps its logging as it was
    with _loggers_at(quiet, logging.CRITICAL), _client(args) as client:
        if args.what == "info":
            out = _info(client)
        elif args.what == "dtc":
            out = _dtcs(client, args.clear)
        elif args.what == "read":
            from hil.uds.dids import did_name

            out = {"did": f"0x{args.did:04X}", "name": did_name(args.did),
                   "value": _read(client, args.did)}
        else:
            out = _routine(client, args.name, args.hold_s)
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        _print(out)
    return 0


def _info(client: Any) -> dict[str, Any]:
    from hil.uds.dids import did_name

    return {f"0x{did:04X}": {"name": did_name(did), "value": _read(client, did)}
            for did in INFO_DIDS}


def _dtcs(client: Any, clear: bool) -> dict[str, Any]:
    from hil.diag.dtc import dtc_table, uds_to_spn_fmi
    from hil.uds.dids import decode_snapshot

    if clear:
        _call("ClearDiagnosticInformation", lambda: client.clear_dtc(GROUP_ALL_DTCS))
    table = {d.uds_dtc: d for d in dtc_table()}
    found = _call("ReadDTCInformation 0x02",
                  lambda: client.get_dtc_by_status_mask(DTC_MASK_ALL)).service_data.dtcs
    rows = []
    for dtc in found:
        snap = _call(f"ReadDTCInformation 0x04 DTC 0x{dtc.id:06X}",
                     lambda d=dtc.id: client.get_dtc_snapshot_by_dtc_number(
                         d, record_number=1)).service_data.dtcs
        pairs = [(s.did, s.data) for d in snap for s in d.snapshots]
        defn = table.get(dtc.id)
        spn, fmi = uds_to_spn_fmi(dtc.id)
        st = dtc.status
        rows.append({
            "dtc": f"0x{dtc.id:06X}", "spn": spn, "fmi": fmi,
            "key": defn.key if defn else None, "text": defn.text if defn else None,
            "status": f"0x{st.get_byte_as_int():02X}",
            "test_failed": st.test_failed, "confirmed": st.confirmed,
            "failed_since_last_clear": st.test_failed_since_last_clear,
            "freeze_frame": decode_snapshot(pairs),
        })
    return {"cleared": clear, "dtcs": rows}


def _routine(client: Any, name: str, hold_s: float | None) -> dict[str, Any]:
    rid = ROUTINE_IDS[name]
    if name == "self-test":
        from hil.can import frames

        r = _call("RoutineControl self-test", lambda: client.start_routine(rid))
        rec = r.service_data.routine_status_record
        bits = {n: {"stale_or_missing": bool(b & 1), "invalid": bool(b & 2),
                    "rejects": bool(b & 4)} for n, b in zip(frames.INPUTS, rec[1:], strict=False)}
        return {"routine": name, "passed": rec[:1] == b"\0", "inputs": bits}
    _call("DiagnosticSessionControl extended", lambda: client.change_session(EXTENDED_SESSION))
    _call("RoutineControl hold-neutral start", lambda: client.start_routine(rid))
    print("valve held neutral (SAFE, reason \"diagnostic routine\"); "
          + (f"releasing in {hold_s:g} s" if hold_s else "Ctrl-C releases it"),
          file=sys.stderr)
    stop = threading.Event()
    old = signal.signal(signal.SIGINT, lambda *_: stop.set())
    try:
        t_end = time.monotonic() + hold_s if hold_s else None
        while not stop.wait(TESTER_PRESENT_EVERY_S if t_end is None
                            else max(0.0, min(TESTER_PRESENT_EVERY_S,
                                              t_end - time.monotonic()))):
            if t_end is not None and time.monotonic() >= t_end:
                break
            _call("TesterPresent", client.tester_present)  # keeps the session (S3)
    finally:
        signal.signal(signal.SIGINT, old)
        _call("RoutineControl hold-neutral stop", lambda: client.stop_routine(rid))
    return {"routine": name, "held_s": hold_s, "released": True}


def _print(out: dict[str, Any]) -> None:
    """Readable output: one line per item."""
    if "dtcs" in out:
        if out["cleared"]:
            print("fault memory cleared")
        if not out["dtcs"]:
            print("no DTCs")
        for r in out["dtcs"]:
            flags = ", ".join(k for k in ("test_failed", "confirmed", "failed_since_last_clear")
                              if r[k])
            print(f"{r['dtc']}  SPN {r['spn']} FMI {r['fmi']}  {r['key'] or '?'}: "
                  f"{r['text'] or ''}  status {r['status']} ({flags or 'none'})")
            ff = r["freeze_frame"]
            if ff:
                print("    freeze frame: " + ", ".join(
                    f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                    for k, v in ff.items()))
        return
    if "routine" in out:
        if out["routine"] == "self-test":
            print(f"self-test {'passed' if out['passed'] else 'FAILED'}")
            for n, b in out["inputs"].items():
                bad = [k for k, v in b.items() if v]
                print(f"  {n:16s} {'ok' if not bad else ', '.join(bad)}")
        else:
            print("hold-neutral released")
        return
    if "did" in out:
        print(f"{out['did']} {out['name']}: {_fmt(out['value'])}")
        return
    for did, row in out.items():
        print(f"{did} {row['name']}: {_fmt(row['value'])}")


def _fmt(v: Any) -> str:
    if isinstance(v, dict):
        return ", ".join(f"{k}={x}" for k, x in v.items())
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)

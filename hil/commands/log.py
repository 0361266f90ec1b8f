"""``hil log convert|decode``: CAN logs in the standard formats, a thin face over python-can's
readers and writers (the same as ``python -m can.logconvert``) and cantools' decoding."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from hil.commands.args import COUNT


def register(sub: argparse._SubParsersAction) -> None:
    from hil.can.logtap import FORMATS

    suffixes = " ".join(FORMATS)
    p = sub.add_parser("log", help="convert and decode CAN logs (.blf .asc .log .trc .csv "
                       ".mf4)")
    lsub = p.add_subparsers(dest="log_command", metavar="TOOL")
    p.set_defaults(func=lambda args: (p.print_help(), 0)[1])

    c = lsub.add_parser("convert", help="convert a CAN log to another format (by suffix)",
                        description=f"Reads IN and writes OUT with python-can; the suffixes "
                        f"pick the formats: {suffixes} (MF4 needs asammdf).")
    c.add_argument("input", type=Path, metavar="IN", help="CAN log to read")
    c.add_argument("output", type=Path, metavar="OUT", help="CAN log to write (overwritten)")
    c.set_defaults(func=cmd_convert)

    d = lsub.add_parser("decode", help="print a CAN log's frames decoded with the DBC",
                        description="One line per frame: time [s] from the first frame, "
                        "direction, identifier, message name and its signals in DBC units "
                        "(cantools); frames the DBC does not know are printed raw.")
    d.add_argument("log", type=Path, metavar="LOG", help=f"CAN log ({suffixes})")
    d.add_argument("--dbc", type=Path, default=None, help="DBC file (default: the shipped one)")
    d.add_argument("--limit", type=COUNT, default=None, metavar="N",
                   help="stop after N frames")
    d.add_argument("--json", action="store_true", help="one JSON object per line")
    d.set_defaults(func=cmd_decode)


def cmd_convert(args: argparse.Namespace) -> int:
    """Convert IN to OUT. OUT is written under a temporary name beside it (same suffix: it
    picks python-can's writer) and renamed only when every frame is written and the file is
    closed: a bad or cut input, a full disk or an interrupt leaves OUT as it was."""
    import contextlib

    from hil.can.logtap import LogTapError, check_log_path, open_logger, open_reader
    from hil.common.outputs import atomic_path, check_output_file

    if args.input.resolve() == args.output.resolve():
        raise LogTapError(f"OUT {args.output}: the same file as IN; give another name")
    reader = open_reader(args.input, "IN", complete=True)
    out = check_output_file(check_log_path(args.output, "OUT"), "OUT")

    def write_error(exc: OSError) -> LogTapError:
        return LogTapError(f"OUT {out}: cannot write: {exc.strerror or exc}; nothing was "
                           "written (free some space or choose another place)")

    n = 0
    try:
        # the temporary name ends in OUT's suffix: it picks python-can's writer
        with atomic_path(out, suffix=f".part{out.suffix}") as tmp:
            writer = open_logger(tmp, "OUT")
            try:
                for msg in _frames(reader, args.input, out):
                    try:
                        writer.on_message_received(msg)
                    except OSError as exc:
                        raise write_error(exc) from None
                    n += 1
            except BaseException:
                with contextlib.suppress(Exception):  # closed before the file is removed
                    writer.stop()
                raise
            writer.stop()
    except OSError as exc:  # closing, syncing or renaming OUT
        raise write_error(exc) from None
    finally:
        stop = getattr(reader, "stop", None)
        if stop is not None:
            stop()
    print(f"{args.input} -> {args.output}: {n} frames", file=sys.stderr)
    return 0


def _frames(reader: Any, source: Path, out: Path) -> Iterator[Any]:
    """The frames of ``reader``; a frame it cannot read is one LogTapError naming ``source``
    (IN) and saying that ``out`` is not written."""
    from hil.can.logtap import LogTapError

    frames = iter(reader)
    n = 0
    while True:
        try:
            msg = next(frames)
        except StopIteration:
            return
        except Exception as exc:  # noqa: BLE001 - python-can readers raise many kinds
            raise LogTapError(f"IN {source}: cannot read frame {n + 1}: "
                              f"{exc or type(exc).__name__}; {out} not written") from None
        n += 1
        yield msg


def decode_frame(db: Any, msg: Any) -> tuple[str | None, dict[str, Any]]:
    """(message name, signals) of a frame with cantools; (None, {}) when the DBC does not
    know it or it does not decode."""
    try:
        m = db.get_message_by_frame_id(msg.arbitration_id)
    except KeyError:
        return None, {}
    try:
        values = m.decode(bytes(msg.data), decode_choices=False, scaling=True)
    except Exception:  # noqa: BLE001 - a short or odd frame: show it raw
        return m.name, {}
    return m.name, {k: (float(v) if isinstance(v, float) else v) for k, v in values.items()}


def cmd_decode(args: argparse.Namespace) -> int:
    from hil.can.dbc import load_cantools
    from hil.can.logtap import LogTapError, log_defect, open_reader

    if args.dbc is None:
        from dbc import DEFAULT_DBC

        dbc_path = DEFAULT_DBC
    else:
        dbc_path = args.dbc
    db = load_cantools(dbc_path)  # a bad file is one line naming it
    reader = open_reader(args.log)
    defect = log_defect(args.log)
    if defect is not None:  # decode what is there (a look at a damaged log), but say so
        print(f"hil log decode: warning: LOG {args.log}: {defect}", file=sys.stderr)
    t0 = None
    n = 0
    out = sys.stdout
    try:
        for msg in reader:
            if args.limit is not None and n >= args.limit:
                break
            n += 1
            if t0 is None:
                t0 = msg.timestamp
            name, values = decode_frame(db, msg)
            t = msg.timestamp - t0
            direction = "Rx" if msg.is_rx else "Tx"
            fid = (f"{msg.arbitration_id:08X}" if msg.is_extended_id
                   else f"{msg.arbitration_id:03X}")
            if args.json:
                out.write(json.dumps({"t": round(t, 6), "dir": direction, "id": fid,
                                      "name": name, "signals": values or None,
                                      "data": bytes(msg.data).hex()}) + "\n")
            else:
                sig = " ".join(f"{k}={v:g}" if isinstance(v, float) else f"{k}={v}"
                               for k, v in values.items())
                out.write(f"{t:12.6f} {direction} {fid} {name or '?':<16} "
                          f"{sig or bytes(msg.data).hex()}\n")
    except BrokenPipeError:  # `| head`
        return 0
    except Exception as exc:  # noqa: BLE001 - python-can readers raise many kinds
        raise LogTapError(f"LOG {args.log}: cannot read frame {n + 1}: "
                          f"{exc or type(exc).__name__}") from None
    finally:
        stop = getattr(reader, "stop", None)
        if stop is not None:
            stop()
    return 0

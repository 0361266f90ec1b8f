"""Worst-case CAN bus load of a DBC (every message at its ``GenMsgCycleTime``).

Frame length with worst-case bit stuffing, classic CAN 2.0 (Davis, Burns, Bril, Lukkien,
"Controller Area Network (CAN) schedulability analysis: Refuted, revisited and revised",
Real-Time Systems 35, 2007, eq. 15; it corrects Tindell's original /5 to (g + 8n - 1)/4)::

    bits(n) = g + 8 n + 13 + floor((g + 8 n - 1) / 4)

with ``n`` data bytes and ``g`` the stuffable bits before the data and CRC: g = 34 for 11-bit
identifiers, g = 54 for 29-bit identifiers (SOF 1, base id 11, SRR 1, IDE 1, id extension 18,
RTR 1, r1 r0 2, DLC 4, CRC 15 = 54, plus the 8n data bits). The 13 unstuffed bits are CRC
delimiter 1, ACK slot 1, ACK delimiter 1, end of frame 7 and the 3-bit interframe space.
So an 8-byte extended frame occupies at most 160 bit times (135 for an 11-bit identifier);
without the interframe space it would be 157 (the "8n + 64 + ..." form of the same formula).

Load of one message = bits / (cycle time x bit rate); the total is the sum.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from hil.can.dbc import CYCLE_ATTRIBUTE, DbcError, load_cantools

STUFFABLE_HEADER_BITS_EXTENDED = 54  #: g for 29-bit identifiers (incl. the 15-bit CRC)
STUFFABLE_HEADER_BITS_STANDARD = 34  #: g for 11-bit identifiers (incl. the 15-bit CRC)
UNSTUFFED_TRAILER_BITS = 10  #: CRC delimiter, ACK slot, ACK delimiter, 7-bit EOF
INTERFRAME_SPACE_BITS = 3  #: IFS (intermission) between frames
BITRATE_ATTRIBUTE = "Baudrate"  #: DBC network attribute holding the bit rate [bit/s]
LOAD_LIMIT = 0.30  #: the design limit of swing-hil's bus load (fraction of the bit rate)


class BusloadError(ValueError):
    """Bus load cannot be computed (no bit rate, a message without cycle time)."""

    user_error = True


def frame_bits_worst_case(dlc: int, extended: bool = True, include_ifs: bool = True) -> int:
    """Worst-case bit times of one classic CAN data frame with ``dlc`` data bytes (0..8),
    including worst-case stuffing (and, by default, the 3-bit interframe space)."""
    if not 0 <= dlc <= 8:
        raise ValueError(f"classic CAN data length must be 0..8 bytes, got {dlc}")
    g = STUFFABLE_HEADER_BITS_EXTENDED if extended else STUFFABLE_HEADER_BITS_STANDARD
    stuffable = g + 8 * dlc
    bits = stuffable + UNSTUFFED_TRAILER_BITS + (stuffable - 1) // 4
    return bits + (INTERFRAME_SPACE_BITS if include_ifs else 0)


@dataclass(frozen=True)
class MessageLoad:
    """One message's share of the bus."""

    name: str
    frame_id: int
    extended: bool
    dlc: int
    cycle_s: float  #: [s]
    bits: int  #: worst-case bit times per frame
    bits_per_s: float  #: [bit/s]
    load: float  #: fraction of the bit rate


@dataclass(frozen=True)
class BusloadReport:
    """Per-message and total worst-case load at one bit rate."""

    dbc: Path
    bitrate: int  #: [bit/s]
    rows: tuple[MessageLoad, ...]

    @property
    def total_bits_per_s(self) -> float:
        return sum(r.bits_per_s for r in self.rows)

    @property
    def total_load(self) -> float:
        """Sum of all messages' loads (fraction of the bit rate)."""
        return sum(r.load for r in self.rows)


def dbc_bitrate(db: object) -> int | None:
    """The DBC's ``Baudrate`` network attribute [bit/s] (None when absent)."""
    dbc = getattr(db, "dbc", None)
    attrs = dbc.attributes if dbc is not None else {}
    if BITRATE_ATTRIBUTE in attrs:
        return int(attrs[BITRATE_ATTRIBUTE].value)
    return None


def busload(dbc_path: str | Path | None = None, bitrate: int | None = None,
            include_ifs: bool = True) -> BusloadReport:
    """Worst-case load of every message of a DBC at ``bitrate`` (None = the DBC's Baudrate).

    Raises:
        DbcError: the file cannot be loaded.
        BusloadError: no bit rate anywhere, or a message without a positive cycle time.
    """
    if dbc_path is None:
        from dbc import DEFAULT_DBC

        dbc_path = DEFAULT_DBC
    path = Path(dbc_path)
    db = load_cantools(path)
    rate = bitrate if bitrate is not None else dbc_bitrate(db)
    if rate is None:
        raise BusloadError(f"{path} has no {BITRATE_ATTRIBUTE} attribute; pass --bitrate BPS")
    if rate <= 0:
        raise BusloadError(f"bit rate must be > 0 bit/s, got {rate}")
    rows = []
    for m in db.messages:
        if not m.cycle_time or m.cycle_time <= 0:
            raise BusloadError(f"{path}: message {m.name} has no positive {CYCLE_ATTRIBUTE} "
                               "[ms]; bus load needs every message's cycle time")
        if m.length > 8:
            raise DbcError(f"{path}: message {m.name} is longer than 8 bytes (CAN FD); this "
                           "tool computes classic CAN only")
        cycle_s = m.cycle_time / 1000.0
        bits = frame_bits_worst_case(m.length, m.is_extended_frame, include_ifs)
        bps = bits / cycle_s
        rows.append(MessageLoad(name=m.name, frame_id=m.frame_id, extended=m.is_extended_frame,
                                dlc=m.length, cycle_s=cycle_s, bits=bits, bits_per_s=bps,
                                load=bps / rate))
    return BusloadReport(dbc=path, bitrate=int(rate), rows=tuple(rows))


def dto_load(dto_dlcs: Sequence[int], rate_hz: float, bitrate: int,
             name: str = "XCP DAQ") -> MessageLoad:
    """The load of XCP DAQ: one sample's DTO frames (their data lengths, 29-bit ids) sent
    ``rate_hz`` times a second; a row of the report (its cycle: the sample period)."""
    if rate_hz <= 0:
        raise BusloadError(f"DAQ rate must be > 0 Hz, got {rate_hz}")
    bits = sum(frame_bits_worst_case(n, True) for n in dto_dlcs)
    bps = bits * rate_hz
    dlc = max(dto_dlcs, default=0)
    return MessageLoad(name=name, frame_id=0, extended=True, dlc=dlc, cycle_s=1.0 / rate_hz,
                       bits=bits, bits_per_s=bps, load=bps / bitrate)


def with_rows(report: BusloadReport, *rows: MessageLoad) -> BusloadReport:
    """``report`` with more rows (DAQ traffic beside the DBC's frames)."""
    return BusloadReport(dbc=report.dbc, bitrate=report.bitrate, rows=(*report.rows, *rows))


def fitting_prescaler(report: BusloadReport, dto_dlcs: Sequence[int], rate_hz: float,
                      limit: float = LOAD_LIMIT, max_prescaler: int = 255) -> int | None:
    """The smallest XCP prescaler (every n-th sample of ``rate_hz``) whose DAQ keeps the
    DBC's ``report`` below ``limit``; None when not even ``max_prescaler`` does (XCP
    SET_DAQ_LIST_MODE: a prescaler is one byte)."""
    for n in range(1, max_prescaler + 1):
        row = dto_load(dto_dlcs, rate_hz / n, report.bitrate)
        if report.total_load + row.load < limit:
            return n
    return None


def format_report(report: BusloadReport, limit: float = LOAD_LIMIT) -> str:
    """The report as a plain-text table with a verdict against ``limit`` (a fraction)."""
    head = f"{'message':<16} {'id':>10} {'DLC':>3} {'cycle ms':>8} {'bits':>5} " \
           f"{'kbit/s':>8} {'load %':>7}"
    lines = [f"worst-case bus load of {report.dbc} at {report.bitrate / 1000:g} kbit/s "
             "(worst-case bit stuffing, 3-bit IFS)", head, "-" * len(head)]
    for r in report.rows:
        fid = "-" if r.frame_id == 0 else (f"{r.frame_id:08X}" if r.extended
                                             else f"{r.frame_id:03X}")
        lines.append(f"{r.name:<16} {fid:>10} {r.dlc:>3} {r.cycle_s * 1000:>8g} {r.bits:>5} "
                     f"{r.bits_per_s / 1000:>8.2f} {r.load * 100:>7.2f}")
    lines.append("-" * len(head))
    total = report.total_load
    lines.append(f"{'total':<16} {'':>10} {'':>3} {'':>8} {'':>5} "
                 f"{report.total_bits_per_s / 1000:>8.2f} {total * 100:>7.2f}")
    verdict = "OK" if total < limit else "OVER"
    lines.append(f"{verdict}: total {total * 100:.2f} % {'<' if total < limit else '>='} "
                 f"limit {limit * 100:g} %")
    return "\n".join(lines)

"""The XCP command processor (ASAM MCD-1 XCP 1.x on CAN): command packets in, response
packets out, and the DAQ lists' DTO packets for each tick sample. No I/O and no threads: the
sidecar (hil/xcp/sidecar.py) feeds it from its own thread; tests feed it directly.

Sessions: CONNECT opens one (the resources CAL/PAG and DAQ locked when a key file protects
them), DISCONNECT or a session timeout (the sidecar) closes it, stopping every DAQ list and
dropping staged writes. Every refused command gets the error packet the standard names for
it (part 2, the commands' "Negative response" tables); a command the slave does not know or
does not offer gets ERR_CMD_UNKNOWN, a packet too short for its command ERR_CMD_SYNTAX.

DAQ: dynamic configuration, FREE_DAQ -> ALLOC_DAQ -> ALLOC_ODT -> ALLOC_ODT_ENTRY in that
order (out of order: ERR_SEQUENCE), ODT entries only on whole measurement objects
(WRITE_DAQ elsewhere: ERR_OUT_OF_RANGE), one event channel (the controller's tick), absolute
ODT numbers as PIDs, optional 4-byte timestamps in 1 us of the tick's clock.
"""

from __future__ import annotations

import operator
import os
import struct
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field

from controller.params import ControllerParams
from hil import version
from hil.xcp import protocol as P  # noqa: N812 - the standard's constants, short
from hil.xcp.memory import CalPage, MeasObject, WriteRefusedError
from hil.xcp.protocol import Cmd, Err
from hil.xcp.seedkey import SEED_BYTES, KeyFile

__all__ = ["DaqList", "SlaveInfo", "XcpSlave"]

ID_BASE = 0x00F0_0000  #: where GET_ID and GET_DAQ_EVENT_INFO put their text (upload it)
EPK_BASE = 0x00F1_0000  #: the EPK (the A2L's ADDR_EPK): the software's name and version
#: PIDs 0x00..0xFB are DTOs; 0xFC.. are the CTO PIDs (part 2, "The XCP packet")
MAX_DTO_PID = 0xFB
MAX_ODT_ENTRIES_PER_ODT = 7  #: one byte each in a CAN DTO after the PID
MAX_ODT_ENTRY_SIZE = 4  #: [bytes] the largest measurement object
MAX_BS = 32  #: master block mode: DOWNLOAD + DOWNLOAD_NEXT frames in one block at most
#: master block mode is not offered: pyxcp 0.29's block downloader sends the last packet of a
#: two-packet block (a FLOAT64 parameter: 6 + 2 bytes) as a second DOWNLOAD, which by the
#: standard breaks the block; in normal mode every DOWNLOAD is answered and the element is
#: applied once its bytes are all written (hil/xcp/memory.py). The block code stays for
#: masters that ask for it where it is offered (MASTER_BLOCK_MODE = True).
MASTER_BLOCK_MODE = False
MAX_UPLOAD = 255  #: [bytes] one UPLOAD in slave block mode at most
TS_BYTES = P.TIMESTAMP_SIZE_DWORD
_TS_MASK = 0xFFFF_FFFF


@dataclass(frozen=True)
class SlaveInfo:
    """What GET_ID and GET_DAQ_EVENT_INFO tell."""

    a2l_name: str  #: the A2L's file name without extension (GET_ID type 1)
    id_text: str  #: GET_ID type 0: the slave's name, version and the A2L's sha256
    event_name: str = "tick"  #: the one event channel: the controller's tick
    event_cycle_ms: int = 5  #: its period [ms]


@dataclass
class _Entry:
    address: int
    size: int
    fmt: str  #: struct code of the element
    index: int  #: its measurement object's position (sample_values order)


@dataclass
class DaqList:
    """One dynamic DAQ list."""

    odts: list[list[_Entry | None]] = field(default_factory=list)
    mode: int = 0
    event: int = 0
    prescaler: int = 1
    priority: int = 0
    first_pid: int = 0
    selected: bool = False
    running: bool = False
    configured: bool = False  #: SET_DAQ_LIST_MODE given
    countdown: int = 0  #: samples until the next one sent (prescaler)
    #: per ODT: its struct, the getter of its entries' values from a sample (always a
    #: tuple), whether it carries the timestamp
    packers: list[tuple[struct.Struct, Callable[[tuple[float, ...]], tuple[float, ...]], bool]
                  ] = field(default_factory=list)


class XcpSlave:
    """One XCP slave: :meth:`command` answers a command packet; :meth:`dtos` gives the DTO
    packets of one tick sample."""

    def __init__(self, info: SlaveInfo, working: CalPage, reference: CalPage,
                 meas: tuple[MeasObject, ...], clock_us: Callable[[], int],
                 apply: Callable[[ControllerParams], None], key_file: KeyFile | None,
                 max_daq_lists: int, max_odt_entries: int,
                 latest: Callable[[], tuple[float, ...] | None] = lambda: None,
                 slave_block_mode: bool = False) -> None:
        """``apply``: hand a checked new parameter set to the loop; ``clock_us``: the tick's
        clock [us]; ``latest``: the newest tick's measurement values (polled UPLOAD)."""
        self.info = info
        self.working, self.reference = working, reference
        self.meas = meas
        self._meas_by_addr = {m.address: (i, m) for i, m in enumerate(meas)}
        self.meas_start = min(m.address for m in meas)
        self.meas_end = max(m.address + m.size for m in meas)
        self.clock_us = clock_us
        self.apply = apply
        self.key_file = key_file
        self.max_daq_lists = max_daq_lists
        self.max_odt_entries = max_odt_entries
        self.latest = latest
        self.slave_block_mode = slave_block_mode
        self.protected = (P.RES_CAL_PAG | P.RES_DAQ) if key_file is not None else 0
        self.connected = False
        self.locked = self.protected
        self.mta = 0
        self.ecu_page = 0  #: the page the controller runs on (0 working, 1 reference)
        self.xcp_page = 0  #: the page the tool reads and writes
        self.daq: list[DaqList] = []
        self._alloc = 0  #: 0 freed, 1 lists, 2 ODTs, 3 entries allocated
        self._entries_used = 0
        self._ptr: tuple[int, int, int] | None = None
        self._seed: tuple[int, bytes] | None = None
        self._key_rx = b""
        self._key_left = 0
        self._id_data = b""
        self._block_left = 0  #: bytes still due in a DOWNLOAD block
        self.last_refusal = ""  #: why the last write was refused (for the log)
        self.writes = 0  #: accepted parameter changes
        self.dto_seq = 0

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def _err(code: Err, *extra: int) -> list[bytes]:
        return [bytes([P.PID_ERR, code, *extra])]

    @staticmethod
    def _ok(*data: int) -> list[bytes]:
        return [bytes([P.PID_RES, *data])]

    def _daq_running(self) -> bool:
        return any(d.running for d in self.daq)

    def close_session(self) -> None:
        """DISCONNECT, a session timeout, a wrong key: DAQ stopped, resources locked again,
        staged writes dropped (the DAQ configuration stays until FREE_DAQ)."""
        self.connected = False
        self.locked = self.protected
        self._seed = None
        self._block_left = 0
        self.working.discard()
        for d in self.daq:
            d.running = d.selected = False

    # ------------------------------------------------------------------ commands
    def command(self, cto: bytes) -> list[bytes]:
        """The response packets to one command packet (none for DOWNLOAD_NEXT inside a block,
        and for anything while not connected except CONNECT)."""
        if not cto:
            return []
        pid = cto[0]
        if not self.connected and pid != Cmd.CONNECT:
            return []  # part 2: a slave not connected answers only CONNECT
        if pid != Cmd.DOWNLOAD_NEXT and self._block_left:
            self._block_left = 0  # a block broken by another command
            self.working.discard()
        handler = _HANDLERS.get(pid)
        if handler is None:
            return self._err(Err.CMD_UNKNOWN)
        need = _MIN_LEN.get(pid, 1)
        if len(cto) < need:
            return self._err(Err.CMD_SYNTAX)
        resource = _PROTECTED.get(pid, 0)
        if resource & self.locked:
            return self._err(Err.ACCESS_LOCKED)
        return handler(self, cto)

    def _connect(self, c: bytes) -> list[bytes]:
        if c[1] != 0:  # 0 normal; 1 user defined (not offered)
            return self._err(Err.OUT_OF_RANGE)
        if not self.connected:
            self.close_session()
            self.connected = True
        res = P.RES_CAL_PAG | P.RES_DAQ
        basic = P.COMM_BASIC_OPTIONAL  # Intel byte order, byte granularity
        if self.slave_block_mode:
            basic |= P.COMM_BASIC_SLAVE_BLOCK_MODE
        return self._ok(res, basic, P.CAN_MAX_CTO, *struct.pack("<H", P.CAN_MAX_DTO),
                        P.PROTOCOL_LAYER_VERSION, P.TRANSPORT_LAYER_VERSION)

    def _disconnect(self, c: bytes) -> list[bytes]:
        self.close_session()
        return self._ok()

    def _get_status(self, c: bytes) -> list[bytes]:
        session = P.SESSION_DAQ_RUNNING if self._daq_running() else 0
        return self._ok(session, self.locked, 0, 0, 0)

    def _synch(self, c: bytes) -> list[bytes]:
        self._block_left = 0
        return self._err(Err.CMD_SYNCH)

    def _comm_mode_info(self, c: bytes) -> list[bytes]:
        opt = P.COMM_OPT_MASTER_BLOCK_MODE if MASTER_BLOCK_MODE else 0
        return self._ok(0, opt, 0, MAX_BS if MASTER_BLOCK_MODE else 0, 0, 0,
                        P.DRIVER_VERSION)

    def _get_id(self, c: bytes) -> list[bytes]:
        kind = c[1]
        if kind == P.ID_ASCII:
            text = self.info.id_text
        elif kind == P.ID_A2L_NAME:
            text = self.info.a2l_name
        elif kind == P.ID_A2L_PATH:
            text = self.info.a2l_name + ".a2l"
        else:
            return self._ok(0, 0, 0, 0, 0, 0, 0)  # length 0: this identification not offered
        self._id_data = text.encode()
        self.mta = ID_BASE
        return self._ok(0, 0, 0, *struct.pack("<I", len(self._id_data)))

    def _get_seed(self, c: bytes) -> list[bytes]:
        if len(c) < 3:
            return self._err(Err.CMD_SYNTAX)
        mode, resource = c[1], c[2]
        if mode != 0 or resource not in (P.RES_CAL_PAG, P.RES_DAQ):
            return self._err(Err.OUT_OF_RANGE)
        if not resource & self.locked:
            return self._ok(0)  # unprotected or unlocked: seed length 0
        seed = os.urandom(SEED_BYTES)
        self._seed = (resource, seed)
        self._key_rx, self._key_left = b"", 0
        return self._ok(len(seed), *seed)

    def _unlock(self, c: bytes) -> list[bytes]:
        if self._seed is None:
            return self._err(Err.SEQUENCE)
        length = c[1]
        if self._key_left == 0:
            self._key_left = length
        elif length != self._key_left:
            self._seed = None
            return self._err(Err.SEQUENCE)
        part = c[2:2 + min(length, P.CAN_MAX_CTO - 2)]
        self._key_rx += part
        self._key_left -= len(part)
        if self._key_left > 0:
            return self._ok(self.locked)
        resource, seed = self._seed
        self._seed = None
        assert self.key_file is not None
        if self._key_rx != self.key_file.key(resource, seed):
            self.close_session()  # part 2, UNLOCK: a wrong key ends the session
            return self._err(Err.ACCESS_LOCKED)
        self.locked &= ~resource
        return self._ok(self.locked)

    def _set_mta(self, c: bytes) -> list[bytes]:
        (self.mta,) = struct.unpack_from("<I", c, 4)
        if c[3] != 0:
            return self._err(Err.OUT_OF_RANGE)  # one address space: extension 0
        return self._ok()

    def _read(self, address: int, n: int) -> bytes | None:
        """``n`` bytes of the address map at ``address``, or None outside it."""
        page = self.working if self.xcp_page == 0 else self.reference
        if page.covers(address, n):
            return page.read(address, n)
        if self.meas_start <= address and address + n <= self.meas_end:
            return self._meas_image()[address - self.meas_start:address - self.meas_start + n]
        epk = epk_text().encode()
        if address >= EPK_BASE and address + n <= EPK_BASE + len(epk):
            return epk[address - EPK_BASE:address - EPK_BASE + n]
        if address >= ID_BASE and address + n <= ID_BASE + len(self._id_data):
            return self._id_data[address - ID_BASE:address - ID_BASE + n]
        return None

    def _meas_image(self) -> bytes:
        values = self.latest()
        buf = bytearray(self.meas_end - self.meas_start)
        if values is not None:
            for m, v in zip(self.meas, values, strict=True):
                off = m.address - self.meas_start
                struct.pack_into("<" + _FMT[m.datatype], buf, off, _clamp(m.datatype, v))
        return bytes(buf)

    def _upload_at(self, address: int, n: int) -> list[bytes]:
        if n == 0 or n > (MAX_UPLOAD if self.slave_block_mode else P.CAN_MAX_CTO - 1):
            return self._err(Err.OUT_OF_RANGE)
        data = self._read(address, n)
        if data is None:
            return self._err(Err.ACCESS_DENIED)
        self.mta = address + n
        chunk = P.CAN_MAX_CTO - 1  # slave block mode: 7 data bytes per response packet
        return [bytes([P.PID_RES]) + data[i:i + chunk] for i in range(0, n, chunk)]

    def _upload(self, c: bytes) -> list[bytes]:
        return self._upload_at(self.mta, c[1])

    def _short_upload(self, c: bytes) -> list[bytes]:
        n = c[1]
        if n > P.CAN_MAX_CTO - 1:
            return self._err(Err.OUT_OF_RANGE)
        if c[3] != 0:
            return self._err(Err.OUT_OF_RANGE)
        (address,) = struct.unpack_from("<I", c, 4)
        return self._upload_at(address, n)

    def _build_checksum(self, c: bytes) -> list[bytes]:
        (size,) = struct.unpack_from("<I", c, 4)
        data = self._read(self.mta, size) if size else None
        if data is None:
            return self._err(Err.OUT_OF_RANGE, 0, 0, 0, 0, 0, 0)  # MTA block outside the map
        self.mta += size
        return self._ok(P.CHECKSUM_CRC_32, 0, 0, *struct.pack("<I", zlib.crc32(data)))

    def _write(self, data: bytes) -> list[bytes]:
        """Stage ``data`` at the MTA; apply the new set once whole (:class:`CalPage`)."""
        if self.xcp_page != 0:
            self._block_left = 0
            return self._err(Err.WRITE_PROTECTED)  # the reference page is the file
        address = self.mta
        try:
            new = self.working.write(address, data, "XCP DOWNLOAD")
        except WriteRefusedError as exc:
            self._block_left = 0
            self.last_refusal = str(exc)
            return self._err(Err[exc.reason])
        self.mta = address + len(data)
        if new is not None:
            self.working.commit(new)
            self.writes += 1
            if self.ecu_page == 0:
                self.apply(new)
        return [] if self._block_left else self._ok()

    def _download(self, c: bytes) -> list[bytes]:
        n = c[1]
        room = P.CAN_MAX_CTO - 2
        if n == 0 or n > (MAX_BS * room if MASTER_BLOCK_MODE else room):
            return self._err(Err.OUT_OF_RANGE)
        if n > room:  # master block mode: the rest follows in DOWNLOAD_NEXT
            data = c[2:2 + room]
            if len(data) < room:
                return self._err(Err.CMD_SYNTAX)
            self._block_left = n - room
            return self._write(data)
        data = c[2:2 + n]
        if len(data) < n:
            return self._err(Err.CMD_SYNTAX)
        return self._write(data)

    def _download_next(self, c: bytes) -> list[bytes]:
        n = c[1]
        if self._block_left == 0 or n != self._block_left:
            expected = self._block_left
            self._block_left = 0
            self.working.discard()
            return self._err(Err.SEQUENCE, expected)
        room = P.CAN_MAX_CTO - 2
        data = c[2:2 + min(n, room)]
        if len(data) < min(n, room):
            self._block_left = 0
            self.working.discard()
            return self._err(Err.CMD_SYNTAX)
        self._block_left = n - len(data)
        return self._write(data)

    def _set_cal_page(self, c: bytes) -> list[bytes]:
        mode, segment, page = c[1], c[2], c[3]
        if segment != 0 and not mode & P.PAGE_MODE_ALL:
            return self._err(Err.SEGMENT_NOT_VALID)
        if page not in (0, 1):
            return self._err(Err.PAGE_NOT_VALID)
        if not mode & (P.PAGE_MODE_ECU | P.PAGE_MODE_XCP):
            return self._err(Err.MODE_NOT_VALID)
        if mode & P.PAGE_MODE_XCP:
            self.xcp_page = page
        if mode & P.PAGE_MODE_ECU and page != self.ecu_page:
            self.ecu_page = page
            self.apply(self.working.params if page == 0 else self.reference.params)
        return self._ok()

    def _get_cal_page(self, c: bytes) -> list[bytes]:
        mode, segment = c[1], c[2]
        if segment != 0:
            return self._err(Err.SEGMENT_NOT_VALID)
        if mode == P.PAGE_MODE_ECU:
            return self._ok(0, 0, self.ecu_page)
        if mode == P.PAGE_MODE_XCP:
            return self._ok(0, 0, self.xcp_page)
        return self._err(Err.MODE_NOT_VALID)

    # ------------------------------------------------------------------ DAQ configuration
    def _free_daq(self, c: bytes) -> list[bytes]:
        self.daq = []
        self._alloc = 0
        self._entries_used = 0
        self._ptr = None
        return self._ok()

    def _alloc_daq(self, c: bytes) -> list[bytes]:
        (count,) = struct.unpack_from("<H", c, 2)
        if self._alloc != 0 or self.daq:
            return self._err(Err.SEQUENCE)
        if count > self.max_daq_lists:
            return self._err(Err.MEMORY_OVERFLOW)
        self.daq = [DaqList() for _ in range(count)]
        self._alloc = 1
        return self._ok()

    def _list(self, c: bytes) -> DaqList | None:
        (n,) = struct.unpack_from("<H", c, 2)
        return self.daq[n] if n < len(self.daq) else None

    def _alloc_odt(self, c: bytes) -> list[bytes]:
        if self._alloc not in (1, 2):
            return self._err(Err.SEQUENCE)
        d = self._list(c)
        if d is None:
            return self._err(Err.OUT_OF_RANGE)
        if d.odts:
            return self._err(Err.SEQUENCE)
        count = c[4]
        total = sum(len(x.odts) for x in self.daq) + count
        if total > MAX_DTO_PID + 1:
            return self._err(Err.MEMORY_OVERFLOW)
        d.odts = [[] for _ in range(count)]
        self._alloc = 2
        return self._ok()

    def _alloc_odt_entry(self, c: bytes) -> list[bytes]:
        if self._alloc not in (2, 3):
            return self._err(Err.SEQUENCE)
        d = self._list(c)
        if d is None or c[4] >= len(d.odts):
            return self._err(Err.OUT_OF_RANGE)
        odt, count = d.odts[c[4]], c[5]
        if odt:
            return self._err(Err.SEQUENCE)
        if count > MAX_ODT_ENTRIES_PER_ODT:
            return self._err(Err.OUT_OF_RANGE)
        if self._entries_used + count > self.max_odt_entries:
            return self._err(Err.MEMORY_OVERFLOW)
        odt.extend([None] * count)
        self._entries_used += count
        self._alloc = 3
        return self._ok()

    def _set_daq_ptr(self, c: bytes) -> list[bytes]:
        d = self._list(c)
        if d is None or c[4] >= len(d.odts) or c[5] >= len(d.odts[c[4]]):
            return self._err(Err.OUT_OF_RANGE)
        if d.running:
            return self._err(Err.DAQ_ACTIVE)
        (n,) = struct.unpack_from("<H", c, 2)
        self._ptr = (n, c[4], c[5])
        return self._ok()

    def _write_daq(self, c: bytes) -> list[bytes]:
        if self._ptr is None:
            return self._err(Err.SEQUENCE)
        n, odt_i, entry_i = self._ptr
        odt = self.daq[n].odts[odt_i]
        if entry_i >= len(odt):
            return self._err(Err.OUT_OF_RANGE)  # past the ODT's last entry
        bit, size, ext = c[1], c[2], c[3]
        (address,) = struct.unpack_from("<I", c, 4)
        hit = self._meas_by_addr.get(address)
        if bit != P.NO_BIT_OFFSET or ext != 0 or hit is None or hit[1].size != size:
            return self._err(Err.OUT_OF_RANGE)  # an element is a whole measurement object
        used = sum(e.size for e in odt[:entry_i] if e is not None)
        if used + size > P.CAN_MAX_DTO - 1:
            return self._err(Err.DAQ_CONFIG)  # more than one DTO holds
        index, m = hit
        odt[entry_i] = _Entry(address, size, _FMT[m.datatype], index)
        self._ptr = (n, odt_i, entry_i + 1)
        return self._ok()

    def _set_daq_list_mode(self, c: bytes) -> list[bytes]:
        mode = c[1]
        d = self._list(c)
        (event,) = struct.unpack_from("<H", c, 4)
        prescaler, priority = c[6], c[7]
        if d is None or event != 0 or prescaler == 0:
            return self._err(Err.OUT_OF_RANGE)
        if mode & (P.DAQ_MODE_DIRECTION_STIM | P.DAQ_MODE_ALTERNATING | P.DAQ_MODE_PID_OFF
                   | P.DAQ_MODE_DTO_CTR):
            return self._err(Err.MODE_NOT_VALID)
        if d.running:
            return self._err(Err.DAQ_ACTIVE)
        if mode & P.DAQ_MODE_TIMESTAMP and d.odts:
            first = sum(e.size for e in d.odts[0] if e is not None)
            if first + TS_BYTES > P.CAN_MAX_DTO - 1:
                return self._err(Err.DAQ_CONFIG)  # the first ODT has no room for the stamp
        d.mode, d.event, d.prescaler, d.priority, d.configured = (mode, event, prescaler,
                                                                 priority, True)
        return self._ok()

    def _first_pid(self, n: int) -> int:
        return sum(len(d.odts) for d in self.daq[:n])

    def _prepare(self, d: DaqList) -> bool:
        """The DTO packers of a list (False: an entry was never written)."""
        packers = []
        for i, odt in enumerate(d.odts):
            if any(e is None for e in odt):
                return False
            ts = i == 0 and bool(d.mode & P.DAQ_MODE_TIMESTAMP)
            fmt = "<B" + ("I" if ts else "") + "".join(e.fmt for e in odt if e is not None)
            idx = [e.index for e in odt if e is not None]
            # one C call per ODT on the slave's thread, which shares the GIL with the tick
            # (one entry or none: a slice, so that the getter returns a tuple too)
            get = (operator.itemgetter(*idx) if len(idx) > 1 else
                   operator.itemgetter(slice(idx[0], idx[0] + 1) if idx else slice(0, 0)))
            packers.append((struct.Struct(fmt), get, ts))
        d.packers = packers
        return True

    def _start_stop_daq_list(self, c: bytes) -> list[bytes]:
        mode = c[1]
        d = self._list(c)
        if d is None or mode > P.DAQ_LIST_SELECT:
            return self._err(Err.OUT_OF_RANGE)
        if mode != P.DAQ_LIST_STOP and (not d.configured or not d.odts
                                        or not self._prepare(d)):
            return self._err(Err.DAQ_CONFIG)
        (n,) = struct.unpack_from("<H", c, 2)
        d.first_pid = self._first_pid(n)
        if mode == P.DAQ_LIST_STOP:
            d.running = d.selected = False
        elif mode == P.DAQ_LIST_START:
            d.running, d.countdown = True, 0
        else:
            d.selected = True
        return self._ok(d.first_pid)

    def _start_stop_synch(self, c: bytes) -> list[bytes]:
        mode = c[1]
        if mode == P.SYNCH_STOP_ALL:
            for d in self.daq:
                d.running = d.selected = False
        elif mode in (P.SYNCH_START_SELECTED, P.SYNCH_STOP_SELECTED):
            for d in self.daq:
                if d.selected:
                    d.running, d.countdown = mode == P.SYNCH_START_SELECTED, 0
                    d.selected = False
        else:
            return self._err(Err.MODE_NOT_VALID)
        return self._ok()

    def _get_daq_clock(self, c: bytes) -> list[bytes]:
        return self._ok(0, 0, 0, *struct.pack("<I", self.clock_us() & _TS_MASK))

    def _daq_processor_info(self, c: bytes) -> list[bytes]:
        props = P.DAQ_PROP_DYNAMIC | P.DAQ_PROP_PRESCALER | P.DAQ_PROP_TIMESTAMP
        return self._ok(props, *struct.pack("<HH", self.max_daq_lists, 1), 0,
                        P.DAQ_KEY_ABSOLUTE_ODT)

    def _daq_resolution_info(self, c: bytes) -> list[bytes]:
        ts_mode = TS_BYTES | (P.TIMESTAMP_UNIT_1US << 4)
        return self._ok(1, MAX_ODT_ENTRY_SIZE, 1, 0, ts_mode, *struct.pack("<H", 1))

    def _daq_event_info(self, c: bytes) -> list[bytes]:
        (event,) = struct.unpack_from("<H", c, 2)
        if event != 0:
            return self._err(Err.OUT_OF_RANGE)
        self._id_data = self.info.event_name.encode()
        self.mta = ID_BASE
        return self._ok(P.EVENT_PROP_DAQ, 0xFF, len(self._id_data), self.info.event_cycle_ms,
                        P.EVENT_TIME_UNIT_1MS, 0)

    # ------------------------------------------------------------------ DTOs
    def dtos(self, t_us: int, values: tuple[float, ...]) -> list[bytes]:
        """The DTO packets of one tick sample (``t_us``: its time on the tick's clock
        [us]; ``values``: hil.xcp.memory.sample_values)."""
        out: list[bytes] = []
        for d in self.daq:
            if not d.running:
                continue
            if d.countdown > 0:
                d.countdown -= 1
                continue
            d.countdown = d.prescaler - 1
            pid = d.first_pid
            for k, (packer, get, ts) in enumerate(d.packers):
                if ts:
                    out.append(packer.pack(pid + k, t_us & _TS_MASK, *get(values)))
                else:
                    out.append(packer.pack(pid + k, *get(values)))
        return out


def epk_text() -> str:
    """The EPK: which software serves this address map (the A2L states the same)."""
    return f"swing-hil {version()}"


_FMT = {"FLOAT32_IEEE": "f", "FLOAT64_IEEE": "d", "UBYTE": "B", "SLONG": "i"}


def _clamp(datatype: str, v: float) -> float | int:
    if datatype == "UBYTE":
        return int(v) & 0xFF if v == v else 0
    return v


_HANDLERS: dict[int, Callable[[XcpSlave, bytes], list[bytes]]] = {
    Cmd.CONNECT: XcpSlave._connect,
    Cmd.DISCONNECT: XcpSlave._disconnect,
    Cmd.GET_STATUS: XcpSlave._get_status,
    Cmd.SYNCH: XcpSlave._synch,
    Cmd.GET_COMM_MODE_INFO: XcpSlave._comm_mode_info,
    Cmd.GET_ID: XcpSlave._get_id,
    Cmd.GET_SEED: XcpSlave._get_seed,
    Cmd.UNLOCK: XcpSlave._unlock,
    Cmd.SET_MTA: XcpSlave._set_mta,
    Cmd.UPLOAD: XcpSlave._upload,
    Cmd.SHORT_UPLOAD: XcpSlave._short_upload,
    Cmd.BUILD_CHECKSUM: XcpSlave._build_checksum,
    Cmd.DOWNLOAD: XcpSlave._download,
    Cmd.DOWNLOAD_NEXT: XcpSlave._download_next,
    Cmd.SET_CAL_PAGE: XcpSlave._set_cal_page,
    Cmd.GET_CAL_PAGE: XcpSlave._get_cal_page,
    Cmd.FREE_DAQ: XcpSlave._free_daq,
    Cmd.ALLOC_DAQ: XcpSlave._alloc_daq,
    Cmd.ALLOC_ODT: XcpSlave._alloc_odt,
    Cmd.ALLOC_ODT_ENTRY: XcpSlave._alloc_odt_entry,
    Cmd.SET_DAQ_PTR: XcpSlave._set_daq_ptr,
    Cmd.WRITE_DAQ: XcpSlave._write_daq,
    Cmd.SET_DAQ_LIST_MODE: XcpSlave._set_daq_list_mode,
    Cmd.START_STOP_DAQ_LIST: XcpSlave._start_stop_daq_list,
    Cmd.START_STOP_SYNCH: XcpSlave._start_stop_synch,
    Cmd.GET_DAQ_CLOCK: XcpSlave._get_daq_clock,
    Cmd.GET_DAQ_PROCESSOR_INFO: XcpSlave._daq_processor_info,
    Cmd.GET_DAQ_RESOLUTION_INFO: XcpSlave._daq_resolution_info,
    Cmd.GET_DAQ_EVENT_INFO: XcpSlave._daq_event_info,
}
#: the shortest packet of each command [bytes] (part 2, each command's packet layout)
_MIN_LEN: dict[int, int] = {
    Cmd.CONNECT: 2, Cmd.GET_ID: 2, Cmd.GET_SEED: 3, Cmd.UNLOCK: 3, Cmd.SET_MTA: 8,
    Cmd.UPLOAD: 2, Cmd.SHORT_UPLOAD: 8, Cmd.BUILD_CHECKSUM: 8, Cmd.DOWNLOAD: 3,
    Cmd.DOWNLOAD_NEXT: 3, Cmd.SET_CAL_PAGE: 4, Cmd.GET_CAL_PAGE: 3, Cmd.ALLOC_DAQ: 4,
    Cmd.ALLOC_ODT: 5, Cmd.ALLOC_ODT_ENTRY: 6, Cmd.SET_DAQ_PTR: 6, Cmd.WRITE_DAQ: 8,
    Cmd.SET_DAQ_LIST_MODE: 8, Cmd.START_STOP_DAQ_LIST: 4, Cmd.START_STOP_SYNCH: 2,
    Cmd.GET_DAQ_EVENT_INFO: 4,
}
#: the resource that protects each command (seed & key)
_PROTECTED: dict[int, int] = {
    Cmd.DOWNLOAD: P.RES_CAL_PAG, Cmd.DOWNLOAD_NEXT: P.RES_CAL_PAG,
    Cmd.SET_CAL_PAGE: P.RES_CAL_PAG,
    **{c: P.RES_DAQ for c in (Cmd.FREE_DAQ, Cmd.ALLOC_DAQ, Cmd.ALLOC_ODT, Cmd.ALLOC_ODT_ENTRY,
                              Cmd.SET_DAQ_PTR, Cmd.WRITE_DAQ, Cmd.SET_DAQ_LIST_MODE,
                              Cmd.START_STOP_DAQ_LIST, Cmd.START_STOP_SYNCH)},
}

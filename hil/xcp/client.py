"""A small XCP on CAN master for this project's own tools (``hil xcp freeze``): CONNECT,
SET_MTA, UPLOAD in slave block mode, DISCONNECT. Calibration tools use their own masters
(CANape, INCA, pyxcp); the tests check the slave against pyxcp, not against this client.
"""

from __future__ import annotations

import struct
import time

import can

from hil.xcp import protocol as P  # noqa: N812 - the standard's constants, short
from hil.xcp.protocol import Cmd, Err

__all__ = ["XcpClient", "XcpClientError"]

_CHUNK = P.CAN_MAX_CTO - 1  #: data bytes per UPLOAD response packet on CAN
#: [bytes] one UPLOAD in slave block mode at most (its one-byte count, XCP 1.x UPLOAD)
_MAX_BLOCK_UPLOAD = 255


class XcpClientError(RuntimeError):
    """The slave did not answer, or answered with an error (the message says which)."""

    user_error = True


class XcpClient:
    """An XCP master on ``bus`` (commands on ``master_id``, answers on ``slave_id``)."""

    def __init__(self, bus: can.BusABC, master_id: int, slave_id: int,
                 timeout_s: float = 1.0) -> None:
        self.bus, self.master_id, self.slave_id = bus, master_id, slave_id
        self.timeout_s = timeout_s
        self.slave_block_mode = False  #: the slave's CONNECT answer offers slave block mode

    def _send(self, *data: int) -> None:
        self.bus.send(can.Message(arbitration_id=self.master_id, is_extended_id=True,
                                  data=bytes(data)))

    def _answer(self, what: str) -> bytes:
        deadline = time.monotonic() + self.timeout_s
        while (left := deadline - time.monotonic()) > 0:
            msg = self.bus.recv(left)
            if msg is None or msg.arbitration_id != self.slave_id or not msg.data:
                continue
            pid = msg.data[0]
            if pid == P.PID_ERR:
                code = msg.data[1] if len(msg.data) > 1 else -1
                name = Err(code).name if code in Err._value2member_map_ else hex(code)
                raise XcpClientError(f"XCP {what}: the slave answered ERR_{name}")
            if pid == P.PID_RES:
                return bytes(msg.data)
        raise XcpClientError(f"XCP {what}: no answer from 0x{self.slave_id:08X} within "
                             f"{self.timeout_s:g} s (is the controller running with --xcp, "
                             "on this interface and channel?)")

    def connect(self) -> bytes:
        self._send(Cmd.CONNECT, 0)
        res = self._answer("CONNECT")
        # RES, RESOURCE, COMM_MODE_BASIC (bit 6: slave block mode), MAX_CTO, ...
        self.slave_block_mode = len(res) > 2 and bool(res[2] & P.COMM_BASIC_SLAVE_BLOCK_MODE)
        return res

    def disconnect(self) -> None:
        self._send(Cmd.DISCONNECT)
        self._answer("DISCONNECT")

    def upload(self, address: int, n: int) -> bytes:
        """``n`` bytes from ``address`` (SET_MTA, then UPLOADs: up to 255 bytes each in
        slave block mode where the slave offers it, else 7)."""
        self._send(Cmd.SET_MTA, 0, 0, 0, *struct.pack("<I", address))
        self._answer("SET_MTA")
        out = bytearray()
        while len(out) < n:
            k = min(_MAX_BLOCK_UPLOAD if self.slave_block_mode else _CHUNK, n - len(out))
            self._send(Cmd.UPLOAD, k)
            got = bytearray()
            while len(got) < k:
                got += self._answer("UPLOAD")[1:1 + min(_CHUNK, k - len(got))]
            out += got
        return bytes(out)

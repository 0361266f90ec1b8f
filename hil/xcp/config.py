"""The XCP slave's settings: the ``[xcp]`` table of a gateway configuration (hil/deploy/
gateway.py), checked by the :class:`purekit.schema.Key` rules below, into :class:`XcpConfig`.

The CAN identifiers default to J1939 Proprietary A (PGN 0xEF00, J1939-21) between the
calibration tool (source address 0xF1) and the controller (0x21): master -> slave
``0x18EF21F1``, slave -> master ``0x18EFF121``; they are stated in the generated A2L.
"""

from __future__ import annotations

from dataclasses import dataclass

from purekit.schema import Key

__all__ = ["XCP_KEYS", "XcpConfig", "XcpConfigError"]

_CAN_EXT_ID_MAX = 0x1FFF_FFFF  #: the largest 29-bit identifier (ISO 11898-1)


class XcpConfigError(ValueError):
    """An ``[xcp]`` setting is invalid (the message names the file, the key, what is allowed)."""

    user_error = True


@dataclass(frozen=True)
class XcpConfig:
    """Settings of the XCP on CAN slave (docs/calibration.md)."""

    enabled: bool = False  #: run the slave beside the controller service
    master_id: int = 0x18EF21F1  #: CAN id master -> slave (29-bit; CMD/STIM)
    slave_id: int = 0x18EFF121  #: CAN id slave -> master (29-bit; RES/ERR/EV/DAQ)
    #: a session without any command for this long is closed (resources locked) [s] ...
    session_timeout_s: float = 30.0
    #: ... and this long while a DAQ list runs (then its DAQ lists stop: a vanished tool does
    #: not keep the bus loaded); a recording longer than this without a command needs more [s]
    daq_session_timeout_s: float = 600.0
    #: tick samples queued for the DTO sender at most; older ones are dropped and counted
    queue_samples: int = 400
    max_daq_lists: int = 8  #: dynamic DAQ lists at most (MAX_DAQ)
    max_odt_entries: int = 256  #: ODT entries over all DAQ lists at most (DAQ memory)
    #: answer an UPLOAD of up to 255 bytes in several packets (slave block mode, stated in
    #: GET_COMM_MODE_INFO and the A2L); off: a master uploads 7 bytes per command
    slave_block_mode: bool = True
    #: the seed & key file (hil/xcp/seedkey.py); "" = CAL/PAG and DAQ unprotected
    key_file: str = ""

    def __post_init__(self) -> None:
        if self.master_id == self.slave_id:
            raise XcpConfigError(f"[xcp] master_id and slave_id must differ, both are "
                                 f"0x{self.master_id:08X}")


#: the ``[xcp]`` keys: key -> rule (the field it sets, type, range, default)
XCP_KEYS: dict[str, Key] = {
    "enabled": Key("enabled", bool, default=False),
    "master_id": Key("master_id", int, 0, _CAN_EXT_ID_MAX, default=XcpConfig.master_id),
    "slave_id": Key("slave_id", int, 0, _CAN_EXT_ID_MAX, default=XcpConfig.slave_id),
    "session_timeout_s": Key("session_timeout_s", float, 0.0, 3600.0, lo_open=True,
                             default=XcpConfig.session_timeout_s),
    "daq_session_timeout_s": Key("daq_session_timeout_s", float, 0.0, 86400.0, lo_open=True,
                                 default=XcpConfig.daq_session_timeout_s),
    "queue_samples": Key("queue_samples", int, 1, 1_000_000,
                         default=XcpConfig.queue_samples),
    "max_daq_lists": Key("max_daq_lists", int, 1, 64, default=XcpConfig.max_daq_lists),
    "max_odt_entries": Key("max_odt_entries", int, 1, 4096,
                           default=XcpConfig.max_odt_entries),
    "slave_block_mode": Key("slave_block_mode", bool, default=XcpConfig.slave_block_mode),
    "key_file": Key("key_file", str, default=""),
}

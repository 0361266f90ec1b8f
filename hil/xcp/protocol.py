"""XCP protocol constants (ASAM MCD-1 XCP 1.x, protocol layer part 2, and the CAN transport
layer part 3): command codes, packet identifiers, error codes and the bits of the answers.

Every number here is the standard's; the clause is named in the comment of each group.
"""

from __future__ import annotations

from enum import IntEnum

__all__ = ["PID_ERR", "PID_EV", "PID_RES", "Cmd", "Err"]

# -- packet identifiers, slave -> master (part 2, "The XCP packet": CTO PIDs) -------------------
PID_RES = 0xFF  #: positive response
PID_ERR = 0xFE  #: error packet
PID_EV = 0xFD  #: event packet


class Cmd(IntEnum):
    """Command codes (part 2, "Table of command codes")."""

    # standard commands
    CONNECT = 0xFF
    DISCONNECT = 0xFE
    GET_STATUS = 0xFD
    SYNCH = 0xFC
    GET_COMM_MODE_INFO = 0xFB
    GET_ID = 0xFA
    SET_REQUEST = 0xF9
    GET_SEED = 0xF8
    UNLOCK = 0xF7
    SET_MTA = 0xF6
    UPLOAD = 0xF5
    SHORT_UPLOAD = 0xF4
    BUILD_CHECKSUM = 0xF3
    TRANSPORT_LAYER_CMD = 0xF2
    USER_CMD = 0xF1
    # calibration commands
    DOWNLOAD = 0xF0
    DOWNLOAD_NEXT = 0xEF
    DOWNLOAD_MAX = 0xEE
    SHORT_DOWNLOAD = 0xED
    MODIFY_BITS = 0xEC
    # page switching commands
    SET_CAL_PAGE = 0xEB
    GET_CAL_PAGE = 0xEA
    GET_PAG_PROCESSOR_INFO = 0xE9
    GET_SEGMENT_INFO = 0xE8
    GET_PAGE_INFO = 0xE7
    SET_SEGMENT_MODE = 0xE6
    GET_SEGMENT_MODE = 0xE5
    COPY_CAL_PAGE = 0xE4
    # data acquisition commands
    CLEAR_DAQ_LIST = 0xE3
    SET_DAQ_PTR = 0xE2
    WRITE_DAQ = 0xE1
    SET_DAQ_LIST_MODE = 0xE0
    GET_DAQ_LIST_MODE = 0xDF
    START_STOP_DAQ_LIST = 0xDE
    START_STOP_SYNCH = 0xDD
    GET_DAQ_CLOCK = 0xDC
    READ_DAQ = 0xDB
    GET_DAQ_PROCESSOR_INFO = 0xDA
    GET_DAQ_RESOLUTION_INFO = 0xD9
    GET_DAQ_LIST_INFO = 0xD8
    GET_DAQ_EVENT_INFO = 0xD7
    FREE_DAQ = 0xD6
    ALLOC_DAQ = 0xD5
    ALLOC_ODT = 0xD4
    ALLOC_ODT_ENTRY = 0xD3


class Err(IntEnum):
    """Error codes of the error packet (part 2, "Error codes")."""

    CMD_SYNCH = 0x00  #: the answer to SYNCH
    CMD_BUSY = 0x10
    DAQ_ACTIVE = 0x11
    PGM_ACTIVE = 0x12
    CMD_UNKNOWN = 0x20
    CMD_SYNTAX = 0x21
    OUT_OF_RANGE = 0x22
    WRITE_PROTECTED = 0x23
    ACCESS_DENIED = 0x24
    ACCESS_LOCKED = 0x25
    PAGE_NOT_VALID = 0x26
    MODE_NOT_VALID = 0x27
    SEGMENT_NOT_VALID = 0x28
    SEQUENCE = 0x29
    DAQ_CONFIG = 0x2A
    MEMORY_OVERFLOW = 0x30
    GENERIC = 0x31
    VERIFY = 0x32


# -- CONNECT (part 2, "CONNECT"): RESOURCE and COMM_MODE_BASIC bits ------------------------------
RES_CAL_PAG = 0x01
RES_DAQ = 0x04
RES_STIM = 0x08
RES_PGM = 0x10
COMM_BASIC_BYTE_ORDER_MOTOROLA = 0x01  #: clear: Intel (little-endian), what this slave uses
COMM_BASIC_SLAVE_BLOCK_MODE = 0x40
COMM_BASIC_OPTIONAL = 0x80  #: GET_COMM_MODE_INFO gives more
#: GET_COMM_MODE_INFO's COMM_MODE_OPTIONAL
COMM_OPT_MASTER_BLOCK_MODE = 0x01
#: the protocol layer and CAN transport layer versions this slave speaks (1.x: major byte 1)
PROTOCOL_LAYER_VERSION = 0x01
TRANSPORT_LAYER_VERSION = 0x01
#: the driver version of GET_COMM_MODE_INFO (BCD-like: 1.0)
DRIVER_VERSION = 0x10

# -- GET_STATUS (part 2, "GET_STATUS"): CURRENT_SESSION_STATUS bits ------------------------------
SESSION_DAQ_RUNNING = 0x40

# -- GET_ID request types (part 2, "GET_ID") ---------------------------------------------------
ID_ASCII = 0  #: ASCII text
ID_A2L_NAME = 1  #: the ASAM-MC2 file name without path and extension
ID_A2L_PATH = 2  #: ... with path and extension
ID_A2L_URL = 3
ID_A2L_UPLOAD = 4  #: the file itself

# -- SET_CAL_PAGE / GET_CAL_PAGE mode bits (part 2, "SET_CAL_PAGE") --------------------------------
PAGE_MODE_ECU = 0x01
PAGE_MODE_XCP = 0x02
PAGE_MODE_ALL = 0x80

# -- BUILD_CHECKSUM types (part 2, "BUILD_CHECKSUM") ---------------------------------------------
CHECKSUM_CRC_32 = 0x09  #: XCP_CRC_32: the CRC-32 of IEEE 802.3 (zlib.crc32)

# -- DAQ (part 2, "GET_DAQ_PROCESSOR_INFO", "SET_DAQ_LIST_MODE", "GET_DAQ_RESOLUTION_INFO") ----
DAQ_PROP_DYNAMIC = 0x01
DAQ_PROP_PRESCALER = 0x02
DAQ_PROP_TIMESTAMP = 0x10
#: DAQ_KEY_BYTE: identification field "absolute ODT number" (bits 6-7 = 0), no address
#: extension in the ODT (bits 4-5 = 0), optimisation OM_DEFAULT (bits 0-3 = 0)
DAQ_KEY_ABSOLUTE_ODT = 0x00
DAQ_MODE_ALTERNATING = 0x01
DAQ_MODE_DIRECTION_STIM = 0x02
DAQ_MODE_DTO_CTR = 0x08
DAQ_MODE_TIMESTAMP = 0x10
DAQ_MODE_PID_OFF = 0x20
#: TIMESTAMP_MODE: size in bits 0-2 (4 = DWORD), TIMESTAMP_FIXED bit 3, unit in bits 4-7
TIMESTAMP_SIZE_DWORD = 4
TIMESTAMP_FIXED = 0x08
TIMESTAMP_UNIT_1US = 3  #: DAQ_TIMESTAMP_UNIT_1US
#: START_STOP_DAQ_LIST modes and START_STOP_SYNCH modes
DAQ_LIST_STOP, DAQ_LIST_START, DAQ_LIST_SELECT = 0, 1, 2
SYNCH_STOP_ALL, SYNCH_START_SELECTED, SYNCH_STOP_SELECTED = 0, 1, 2
#: GET_DAQ_EVENT_INFO's DAQ_EVENT_PROPERTIES: DAQ (bit 2); time unit 1 ms (6)
EVENT_PROP_DAQ = 0x04
EVENT_TIME_UNIT_1MS = 6
#: WRITE_DAQ: bit offset 0xFF = the element is not a bit
NO_BIT_OFFSET = 0xFF
#: MAX_CTO and MAX_DTO of classical CAN (part 3, "XCP on CAN": one frame of 8 bytes)
CAN_MAX_CTO = 8
CAN_MAX_DTO = 8

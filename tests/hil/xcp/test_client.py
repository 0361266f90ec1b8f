"""The project's own small XCP master (hil/xcp/client.py, ``hil xcp freeze``) against the
slave in this process (tests/hil/xcp/slavebus.py): it reads the page in slave block mode
where the slave offers it."""

from __future__ import annotations

import pytest

from hil.xcp.client import XcpClient
from hil.xcp.memory import CAL_BASE
from hil.xcp.protocol import Cmd
from tests.hil.xcp.slavebus import CFG, SlaveBus, make_slave

PAGE = 0x280  #: [bytes] the calibration page of the default set (docs/calibration.md)


@pytest.mark.parametrize(("block", "uploads"), [(True, 3), (False, 92)])
def test_the_page_is_read_in_blocks_where_the_slave_offers_them(block: bool,
                                                                uploads: int) -> None:
    slave = make_slave(key=None, block=block)
    bus = SlaveBus(slave)
    client = XcpClient(bus, CFG.master_id, CFG.slave_id)
    client.connect()
    assert client.slave_block_mode is block
    image = client.upload(CAL_BASE, PAGE)
    client.disconnect()
    assert image == slave.working.read(CAL_BASE, PAGE)
    # 255 + 255 + 130 bytes in slave block mode; 7 bytes an UPLOAD without it
    assert sum(1 for c in bus.ctos if c[0] == Cmd.UPLOAD) == uploads

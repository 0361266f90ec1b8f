"""CAN: the DBC database, end-to-end protection (CRC, alive counters), the per-node sender and
receiver, packing/parsing at the edge (frames), opening a python-can bus, and the bus load.

Never imports Zenoh, matplotlib, rich or json5, nor anything in ``hil.telemetry``
(tests/test_layers.py checks it): a gateway's controller process needs only this, ``hil.rt``
and the two pure packages.
"""

from hil.common.pythoncan import install as _defer_asammdf

# before any module of this package imports python-can or cantools: asammdf (pandas, pyarrow)
# only for an MF4 log (hil/common/pythoncan.py)
_defer_asammdf()

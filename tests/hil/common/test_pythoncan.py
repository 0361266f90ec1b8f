"""hil.common.pythoncan: ``import can`` through hil leaves asammdf (pandas, pyarrow) unloaded,
and an MF4 log still writes and reads back once asked for. Each case runs in a fresh
interpreter: the test process itself may have imported python-can long before."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

HAS_ASAMMDF = importlib.util.find_spec("asammdf") is not None
needs_asammdf = pytest.mark.skipif(not HAS_ASAMMDF, reason="MF4 needs asammdf: pip install "
                                   "'swing-hil[mf4]' (the test extras include it)")
#: how long one fresh interpreter may take on a loaded machine [s]
TIMEOUT_S = 120.0


def _run(code: str, cwd: Path) -> list[str]:
    res = subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True,
                         text=True, timeout=TIMEOUT_S)
    assert res.returncode == 0, res.stderr[-3000:]
    return res.stdout.split()


@needs_asammdf
def test_python_can_through_hil_leaves_asammdf_unloaded(tmp_path: Path) -> None:
    out = _run("import sys\n"
               "import hil.can.bus, cantools, can\n"
               "print(*(m in sys.modules for m in ('asammdf', 'pandas', 'pyarrow')))\n"
               "import asammdf\n"  # any other import of it works as usual
               "print('asammdf' in sys.modules)", tmp_path)
    assert out == ["False", "False", "False", "True"]


@needs_asammdf
def test_without_hil_python_can_loads_asammdf(tmp_path: Path) -> None:
    """What the finder saves (and why the test above can fail)."""
    assert _run("import sys, can\nprint('asammdf' in sys.modules)", tmp_path) == ["True"]


@needs_asammdf
def test_an_mf4_log_writes_and_reads_back_after_the_deferred_import(tmp_path: Path) -> None:
    code = (
        "import sys\n"
        "from hil.can.logtap import open_logger, open_reader\n"
        "import can\n"
        "assert 'asammdf' not in sys.modules\n"
        "log = open_logger('bus.mf4')\n"
        "for k in range(5):\n"
        "    log(can.Message(arbitration_id=0x0CFF2011 + k, data=bytes([k] * 8),\n"
        "                    is_extended_id=True, timestamp=1.0 + k))\n"
        "log.stop()\n"
        "msgs = list(open_reader('bus.mf4'))\n"
        "print(len(msgs), hex(msgs[-1].arbitration_id), msgs[-1].data[0])\n")
    assert _run(code, tmp_path) == ["5", "0xcff2015", "4"]


def test_enable_mf4_says_false_without_asammdf(tmp_path: Path) -> None:
    code = ("import sys\n"
            "sys.modules['asammdf'] = None\n"  # as if not installed
            "from hil.common.pythoncan import enable_mf4\n"
            "import hil.can.bus\n"
            "print(enable_mf4())")
    assert _run(code, tmp_path) == ["False"]

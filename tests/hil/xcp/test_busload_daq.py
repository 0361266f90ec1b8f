"""XCP DAQ in the bus-load budget (hil/can/busload.py, hil dbc busload --xcp-daq): the DTO
frames of a sample at their worst-case length, the total beside the DBC's frames, and the
smallest prescaler that keeps it under the limit."""

from __future__ import annotations

import subprocess
import sys

from hil.can.busload import (
    LOAD_LIMIT,
    busload,
    dto_load,
    fitting_prescaler,
    frame_bits_worst_case,
    with_rows,
)
from hil.xcp.memory import dto_layout, meas_objects

MEAS = {m.name: m for m in meas_objects()}
LOOP = [MEAS[n] for n in ("omega", "omega_d", "e_w")]


def test_a_sample_s_dto_frames() -> None:
    assert dto_layout(LOOP) == [5, 5, 5, 5]  # PID + timestamp alone, then one FLOAT32 each
    assert dto_layout(LOOP, timestamps=False) == [5, 5, 5]
    everything = dto_layout(meas_objects())
    assert everything[0] == 6 and len(everything) == 17  # the UBYTE beside the timestamp


def test_daq_load_and_the_prescaler_that_fits() -> None:
    report = busload()
    row = dto_load(dto_layout(LOOP), 200.0, report.bitrate)
    assert row.bits == 4 * frame_bits_worst_case(5, True)
    assert row.bits_per_s == 200.0 * row.bits
    total = with_rows(report, row)
    assert total.total_load == report.total_load + row.load > LOAD_LIMIT
    n = fitting_prescaler(report, dto_layout(LOOP), 200.0)
    assert n is not None and n > 1
    fits = report.total_load + dto_load(dto_layout(LOOP), 200.0 / n, report.bitrate).load
    worse = report.total_load + dto_load(dto_layout(LOOP), 200.0 / (n - 1),
                                         report.bitrate).load
    assert fits < LOAD_LIMIT <= worse


def test_hil_dbc_busload_with_daq_says_which_rate_fits() -> None:
    out = subprocess.run([sys.executable, "-m", "hil.cli", "dbc", "busload", "--xcp-daq",
                          "omega,omega_d,e_w"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 1  # over the limit at 200 Hz
    assert "XCP DAQ 3 obj" in out.stdout and "4 DTO frames per sample at 200 Hz" in out.stdout
    n = fitting_prescaler(busload(), dto_layout(LOOP), 200.0)
    assert f"fits: prescaler {n} " in out.stdout
    bad = subprocess.run([sys.executable, "-m", "hil.cli", "dbc", "busload", "--xcp-daq",
                          "omegaa"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "no measurement object omegaa" in bad.stderr
    assert "Traceback" not in bad.stderr

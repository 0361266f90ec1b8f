"""A campaign on a Dask cluster (a scheduler and two workers on 127.0.0.1, dashboards off)
gives the local run's rows, row for row; so do local worker processes."""

from __future__ import annotations

import contextlib
import importlib.util
import os
import shutil
import socket
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from hil.sim.campaign_dask import check_address, connect
from hil.sim.campaign_run import run_campaign
from hil.sim.campaign_spec import CampaignError, make_spec
from tests.hil.sim.test_campaign import comparable, short_scenario

# found, not imported: distributed is imported by the tests' client, on the one worker that runs
# them, not by every worker that collects this module
if importlib.util.find_spec("distributed") is None:
    pytest.skip("could not import 'distributed': dask[distributed] is not installed",
                allow_module_level=True)
REPO = Path(__file__).resolve().parents[3]
DASK = shutil.which("dask", path=str(Path(sys.executable).parent)) or shutil.which("dask")


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def cluster(workers: int = 2) -> Iterator[str]:
    """A scheduler and ``workers`` single-threaded workers as subprocesses on loopback."""
    assert DASK is not None, "the dask command line (dask[distributed]) is not installed"
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = {**os.environ, "DASK_DISTRIBUTED__WORKER__DAEMON": "False"}
    procs = [subprocess.Popen([DASK, "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--no-dashboard"], cwd=REPO, env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        procs += [subprocess.Popen([DASK, "worker", address, "--host", "127.0.0.1",
                                    "--no-dashboard", "--nthreads", "1"], cwd=REPO, env=env,
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                  for _ in range(workers)]
        client = connect(address, timeout_s=30.0)
        try:
            client.wait_for_workers(workers, timeout=60)
        finally:
            client.close()
        yield address
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in reversed(procs):
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()


@pytest.mark.slow
def test_the_cluster_gives_the_local_rows(tmp_path: Path) -> None:
    """Local worker processes give them too: tests/hil/sim/test_campaign_cli.py."""
    spec = make_spec(5, 11, {"payload_1000kg": (0.0, 6.0), "delay_ms": (0.0, 6.0),
                             "sigma_omega": (0.0, 4e-4)}, controllers=("arc", "drc"),
                     scenario=short_scenario(tmp_path))
    here = run_campaign(spec, tmp_path / "here", workers=1, report=False)
    with cluster(2) as address:
        dask = run_campaign(spec, tmp_path / "dask", scheduler=address)
    assert here.complete and dask.complete and len(dask.rows) == 10
    assert comparable(dask.rows) == comparable(here.rows)  # row for row, bit for bit
    assert (tmp_path / "dask" / "summary.json").is_file()


def test_an_unreachable_scheduler_is_one_clear_error() -> None:
    with pytest.raises(CampaignError, match=r"--scheduler tcp://127\.0\.0\.1:.*cannot reach"):
        connect(f"tcp://127.0.0.1:{free_port()}", timeout_s=1.0)
    for bad in ("127.0.0.1:8786", "tcp://127.0.0.1", "tcp://127.0.0.1:0", "http://x:1",
                "tcp://127.0.0.1:65536", "tcp://::1:8786", "tcp://a b:1"):
        with pytest.raises(CampaignError, match="--scheduler"):
            check_address(bad)
    for good in ("tcp://127.0.0.1:8786", "tcp://[::1]:8786", " tcp://dask-1.lab:8786 "):
        assert check_address(good) == good.strip()

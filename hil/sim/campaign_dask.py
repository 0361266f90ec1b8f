"""A campaign's tasks on a running Dask cluster (``hil campaign --scheduler tcp://HOST:PORT``).

The workers need this package importable (the same checkout or install as here): each task
is :func:`hil.sim.campaign_task.run_task` by reference, with the request as JSON, so a worker
computes exactly what a local process computes (the same rows, bit for bit; the test runs
both). Start a cluster on one machine, all on loopback, dashboards off::

    dask scheduler --host 127.0.0.1 --port 8786 --no-dashboard
    dask worker tcp://127.0.0.1:8786 --host 127.0.0.1 --no-dashboard --nthreads 1

(``--nthreads 1`` and one worker per core: the runs are single-threaded Python.)
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from typing import Any

from hil.common.netaddr import AddressError, parse_host_port
from hil.sim.campaign_spec import CampaignError
from hil.sim.campaign_task import run_task

#: seconds to wait for the scheduler before giving up
CONNECT_TIMEOUT_S = 10.0

#: what a scheduler address looks like (in its error)
EXAMPLE_ADDRESS = "tcp://127.0.0.1:8786"


def check_address(address: str) -> str:
    """``tcp://HOST:PORT`` (port > 0; the host as :func:`hil.common.netaddr.parse_host_port`
    reads it) or a CampaignError naming ``--scheduler``."""
    text = address.strip()
    scheme, sep, host_port = text.partition("://")
    try:
        if scheme != "tcp" or not sep:
            raise AddressError("not tcp://")
        _, port = parse_host_port(host_port, example=EXAMPLE_ADDRESS.removeprefix("tcp://"))
        if port == 0:
            raise AddressError("port 0")
    except AddressError as exc:
        raise CampaignError(f"--scheduler {address!r}: expected tcp://HOST:PORT with a port "
                            f"> 0, e.g. {EXAMPLE_ADDRESS} ({exc})") from None
    return text


def connect(address: str, timeout_s: float = CONNECT_TIMEOUT_S) -> Any:
    """A ``distributed.Client`` on the scheduler at ``address`` (CampaignError if it cannot be
    reached or dask.distributed is missing)."""
    address = check_address(address)
    try:
        from distributed import Client
    except ImportError:
        raise CampaignError("--scheduler: dask.distributed is not installed "
                            "(pip install 'dask[distributed]')") from None
    try:
        return Client(address, timeout=f"{timeout_s}s", set_as_default=False)
    except (OSError, TimeoutError) as exc:
        raise CampaignError(f"--scheduler {address}: cannot reach the Dask scheduler "
                            f"({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})"
                            ) from None


def run_on_dask(address: str, spec_text: str, tasks: Sequence[list[int]],
                keep: Callable[[list[dict[str, Any]]], None], stop: threading.Event,
                timeout_s: float = CONNECT_TIMEOUT_S) -> None:
    """Submit every task, ``keep`` each result as it arrives; on ``stop`` cancel what has not
    finished (finished results are kept) and return."""
    client = connect(address, timeout_s)
    try:
        futures = [client.submit(run_task, spec_text, t, pure=False) for t in tasks]
        pending = list(futures)
        while pending and not stop.is_set():
            done = [f for f in pending if f.done()]
            if not done:
                stop.wait(0.1)  # wake up for a signal as well as for results
                continue
            taken = {id(f) for f in done}
            pending = [f for f in pending if id(f) not in taken]
            for fut in done:
                keep(fut.result())
        client.cancel([f for f in futures if not f.done()])
    finally:
        client.close()

"""A full transmit queue for real, in the qemu VM of tools/vcan-vm: the kernel's qdisc on
vcan0 refuses the controller's frames and the raw CAN socket's ``send`` returns ENOBUFS.

vcan has no queue of its own (``noqueue``: it hands each frame on at once), so a queue that
refuses frames has to be given to it. The VM's kernel (Debian's, pruned by tools/vcan-vm to
the boot and CAN modules) has no sch_tbf, sch_netem or sch_plug to hold frames back, but
pfifo is built in (CONFIG_NET_SCH_FIFO=y): ``tc qdisc replace dev vcan0 root pfifo limit 0``
is a queue that is always full. pfifo with a limit below 1 does not let a frame bypass it
into an idle device, so every frame is dropped at enqueue (NET_XMIT_DROP), which the CAN
core's ``can_send`` returns as ENOBUFS: the path a frame takes on a real controller whose
``txqueuelen`` (10) frames wait behind a bus that takes none. Removing the qdisc
(``tc qdisc del``) gives vcan0 back its ``noqueue``.

The controller service runs in this process and ticks on virtual time, one tick per sensor
set, as in tests/vcan/test_vcan_busfail.py. Its bus sends on vcan0 through hil's own
SocketCAN bus (:class:`~hil.can.timestamps.StampedSocketcanBus`, non-blocking writes) and
takes its inputs from vcan1, a second vcan, since the full queue refuses every sender on
vcan0, the inputs' too. What the fault policy says (docs/faults.md, "Bus failures"): a full
queue is counted (``tx_full``), VALVE_CMD is tried again within the tick's budget, the tick
never raises nor blocks, SAFE after ``tx_stall_cycles`` cycles without a sent VALVE_CMD
(``flt_tx_stalled``), and the usual recovery once frames go out again.
"""

from __future__ import annotations

import errno
import subprocess
import time
from collections.abc import Iterator

import can
import pytest

from controller.params import load_controller_params
from hil.can import frames
from hil.can.bus import id_filters, open_bus
from hil.can.codec import Codec
from hil.can.timestamps import StampedSocketcanBus
from hil.rt.clock import VirtualClock
from hil.service.config import ServiceConfig
from hil.service.service import ControllerService, State
from tests.hil.service.test_service import PARAMS, FixedController, input_frames

pytestmark = pytest.mark.vcan

DT = load_controller_params().dt_s
SET_TIMEOUT_S = 10.0  #: a hang guard for the slow VM, not a timing check
TICK_HANG_S = 5.0  #: a tick that takes this long blocked somewhere (a hang guard)
STALL_CYCLES = 4  #: the fault policy's tx_stall_cycles (the service default)
RETRIES = 2  #: tx_retries (the service default)
BUDGET_MS = 2.5  #: tx_retry_budget_ms: the most the settings allow


def sh(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(list(args), check=check, timeout=60, capture_output=True, text=True)


@pytest.fixture(scope="module")
def vcan1() -> Iterator[str]:
    """A second vcan for the inputs (root in the guest)."""
    sh("ip", "link", "add", "dev", "vcan1", "type", "vcan", check=False)
    sh("ip", "link", "set", "up", "vcan1")
    yield "vcan1"
    sh("ip", "link", "del", "dev", "vcan1", check=False)


class SplitBus(can.BusABC):
    """The service's bus: receives on ``rx`` (vcan1), sends on ``tx`` (vcan0), and notes
    every send attempt as (tick, identifier, errno (0 when it went out), perf_counter at
    its start and its end)."""

    def __init__(self, rx: can.BusABC, tx: can.BusABC) -> None:
        self.rx, self.tx = rx, tx
        self.tick = 0
        self.attempts: list[tuple[int, int, int, float, float]] = []
        super().__init__(channel="vcan0")

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.rx._recv_internal(timeout)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        t0 = time.perf_counter()
        try:
            self.tx.send(msg, timeout)
        except can.CanOperationError as exc:
            self.attempts.append((self.tick, msg.arbitration_id, exc.error_code or -1, t0,
                                  time.perf_counter()))
            raise
        self.attempts.append((self.tick, msg.arbitration_id, 0, t0, time.perf_counter()))


class Rig:
    def __init__(self, inputs: str) -> None:
        self.codec_svc, self.codec_tx, self.codec_mon = Codec(), Codec(), Codec()
        ids = [self.codec_svc.frame_id(n) for n in frames.INPUTS]
        self.valve_id = self.codec_svc.frame_id("VALVE_CMD")
        self.rx = open_bus("socketcan", inputs, can_filters=id_filters(ids))
        self.tx = open_bus("socketcan", "vcan0")
        assert isinstance(self.tx, StampedSocketcanBus)  # what the service opens
        self.bus = SplitBus(self.rx, self.tx)
        self.sender = open_bus("socketcan", inputs)
        self.monitor = open_bus("socketcan", "vcan0", can_filters=id_filters([self.valve_id]))
        self.clock = VirtualClock()
        cfg = ServiceConfig(hold_time_s=0.1, tx_retries=RETRIES, tx_retry_wait_ms=0.0,
                            tx_retry_budget_ms=BUDGET_MS, tx_stall_cycles=STALL_CYCLES)
        self.svc = ControllerService(self.bus, self.codec_svc, FixedController(), self.clock,
                                     PARAMS, config=cfg)
        self.k = 0
        self.tick_wall0: list[float] = []  #: each tick's start (the retry budget's base)

    def tick(self) -> float:
        """Inputs on vcan1, wait for the set, one tick; the tick's wall time [s]."""
        for m in input_frames(self.codec_tx, self.k):
            self.sender.send(m)
        assert self.svc.inputs.wait_for_set(self.bus, SET_TIMEOUT_S)
        self.bus.tick = self.k
        t0 = time.perf_counter()
        self.svc.tick(self.clock.now())  # never raises, whatever the interface does
        took = time.perf_counter() - t0
        assert took < TICK_HANG_S, f"a tick took {took:.1f} s: blocked"
        self.tick_wall0.append(self.svc._tick_wall0)
        self.clock.advance(DT)
        self.k += 1
        return took

    def valve_attempts(self, tick: int) -> list[int]:
        return [a[2] for a in self.valve_tries(tick)]

    def valve_tries(self, tick: int) -> list[tuple[int, int, int, float, float]]:
        return [a for a in self.bus.attempts if a[0] == tick and a[1] == self.valve_id]

    def valve_cmds_seen(self) -> int:
        n = 0
        while (m := self.monitor.recv(0.05)) is not None:
            n += m.arbitration_id == self.valve_id
        return n

    def close(self) -> None:
        self.svc.close()
        for b in (self.bus, self.rx, self.tx, self.sender, self.monitor):
            b.shutdown()


def test_a_full_qdisc_is_counted_retried_safe_after_the_stall_cycles_and_recovered(
        vcan1: str) -> None:
    rig = Rig(vcan1)
    try:
        for _ in range(3):
            rig.tick()
        assert rig.svc.state is State.ACTIVE and rig.valve_cmds_seen() >= 1
        sh("ip", "link", "set", "vcan0", "txqueuelen", "10")
        sh("tc", "qdisc", "replace", "dev", "vcan0", "root", "pfifo", "limit", "0")
        first = rig.k
        h = rig.svc.health
        for n in range(1, STALL_CYCLES + 3):
            rig.tick()
            tries = rig.valve_attempts(rig.k - 1)
            # every try refused by the kernel's qdisc with ENOBUFS, at most 1 + tx_retries
            assert tries and set(tries) == {errno.ENOBUFS} and len(tries) <= 1 + RETRIES
            assert h.tx_fail_cycles == n and h.tx_queue_full
            if n < STALL_CYCLES:
                assert rig.svc.state is State.ACTIVE and not h.tx_stalled
            elif n == STALL_CYCLES:  # flt_tx_stalled with this tick's refused VALVE_CMD...
                assert rig.svc.state is State.ACTIVE and h.tx_stalled
            else:  # ...SAFE from the tick after (as with the fake bus)
                assert rig.svc.state is State.SAFE and h.tx_stalled
        refused = [a[2] for a in rig.bus.attempts if a[0] >= first]
        assert refused and set(refused) == {errno.ENOBUFS}
        assert h.tx_full == len(refused)  # every refused attempt counted, each frame's
        # retries within the tick's budget (tx_retry_budget_ms from the tick's start), never
        # past it; and retried where the first try came back with a millisecond of budget
        # left. The service decides after counting and logging the refusal, which in the
        # emulated VM can take that millisecond up (seen: 1.55 ms left, no retry, beside a
        # retried tick with 1.47): so at least one such tick retried, not each one
        left_ms, roomy_tries = [], []
        for t in range(first, rig.k):
            tries = rig.valve_tries(t)
            budget_end = rig.tick_wall0[t] + BUDGET_MS * 1e-3
            # a retry is decided after the try before it came back: that one inside the budget
            assert all(prev[4] <= budget_end for prev in tries[:-1])
            left_ms.append(round((budget_end - tries[0][4]) * 1e3, 2))
            if left_ms[-1] >= 1.0:
                roomy_tries.append(len(tries))
        assert not roomy_tries or max(roomy_tries) > 1, (left_ms, roomy_tries)
        print("budget left after the first VALVE_CMD try [ms]:", left_ms, "retries:",
              [len(rig.valve_tries(t)) - 1 for t in range(first, rig.k)])
        assert rig.valve_cmds_seen() == 0  # nothing reached the bus
        assert "no VALVE_CMD sent for" in rig.svc.reason
        sh("tc", "qdisc", "del", "dev", "vcan0", "root")
        n = 0
        while rig.svc.state is not State.ACTIVE:
            rig.tick()
            n += 1
            assert n < 100
        assert n >= round(0.1 / DT)  # the hold time of the fault policy's recovery
        assert not h.tx_stalled and not h.tx_queue_full and h.tx_fail_cycles == 0
        assert rig.valve_attempts(rig.k - 1) == [0] and rig.valve_cmds_seen() >= n
    finally:
        sh("tc", "qdisc", "del", "dev", "vcan0", "root", check=False)
        rig.close()

"""Wiring the Zenoh telemetry into the controller service, the demo and the emulator.

The service hands every :class:`~hil.service.service.TickRecord` and every event to a
:class:`ServiceTelemetry`, which turns them into JSON records (``hil.telemetry.record``) and
queues them on a non-blocking :class:`~hil.telemetry.publisher.TelemetryPublisher`; the status
queryable answers from :meth:`ServiceTelemetry.status`. With telemetry off the same object wraps a
:class:`~hil.telemetry.publisher.NullPublisher`, so the loop's code path does not change.
"""

from __future__ import annotations

import hashlib
import logging
import platform
import socket
import sys
import time
from collections.abc import Callable
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

from controller.params import ControllerParams
from hil import version as hil_version
from hil.can import frames
from hil.service.service import ControllerService, TickRecord
from hil.telemetry.publisher import NullPublisher, PlantTruthPublisher, TelemetryPublisher
from hil.telemetry.record import STARTING_STATE, make_record
from hil.telemetry.zenoh_config import ZenohOptions, build_config

log = logging.getLogger("hil.telemetry.publisher")

#: where ``hil demo`` listens when nothing else is asked for
DEMO_LISTEN = "tcp/127.0.0.1:7447"


class TelemetryError(RuntimeError):
    """Telemetry could not be started (message says which endpoint/config and what to do)."""

    user_error = True


def _versions() -> dict[str, str]:
    out = {"swing-hil": hil_version(), "python": platform.python_version()}
    for dist in ("python-can", "cantools", "eclipse-zenoh", "numpy"):
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:  # pragma: no cover
            out[dist] = "unknown"
    return out


def file_sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def free_loopback_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def open_publisher(
    opts: ZenohOptions, machine_id: str, status: Callable[[], dict] | None,
    fallback_listen: str | None = None,
) -> tuple[TelemetryPublisher, str]:
    """Open a Zenoh session and its publisher; return it with a description of the endpoint.

    ``fallback_listen``: listen there when the options give no endpoint at all; if that port is
    taken, a free loopback port is used instead (and reported), so a demo always starts.
    """
    if fallback_listen and not (opts.config_file or opts.connect or opts.listen):
        candidates = [fallback_listen, f"tcp/127.0.0.1:{free_loopback_port()}"]
    else:
        candidates = [None]
    last_exc: Exception | None = None
    for listen in candidates:
        o = opts if listen is None else ZenohOptions(mode=opts.mode, listen=(listen,))
        cfg = build_config(o)
        try:
            pub = TelemetryPublisher.open(cfg, machine_id, status_provider=status)
        except Exception as exc:  # noqa: BLE001 - zenoh raises its own error type
            last_exc = exc
            continue
        where = ", ".join([*(f"listen {e}" for e in o.listen),
                           *(f"connect {e}" for e in o.connect)]) or "config file"
        return pub, where
    raise TelemetryError(
        f"cannot open the Zenoh session ({last_exc}); check --zenoh-config/--zenoh-listen/"
        "--zenoh-connect (is the port already in use?), or pass --no-telemetry"
    )


class ServiceTelemetry:
    """Tick and event sink of a :class:`ControllerService`, plus its status answer."""

    def __init__(self, publisher: TelemetryPublisher | NullPublisher) -> None:
        self.publisher = publisher
        self.enabled = not isinstance(publisher, NullPublisher)  # off: no record is even built
        self.service: ControllerService | None = None
        self.config: dict[str, Any] = {}
        self.started = time.monotonic()
        self.versions = _versions()
        #: more status fields, each a callable returning a dict merged into the status
        #: (called on the publisher's drain thread, never on the tick)
        self.extras: list[Callable[[], dict[str, Any]]] = []

    def attach(self, service: ControllerService, params: ControllerParams, controller: str,
               dbc_path: Path, extra: dict[str, Any] | None = None) -> None:
        self.service = service
        self.config = {
            "controller": controller,
            "params": params.name,
            "dt_s": params.dt_s,
            "gains": {"k_w": params.k_w, "k_p": params.k_p, "w_p": params.w_p,
                      "C_s1": params.C_s1, "eps_p": params.eps_p, "Gamma": list(params.Gamma)},
            "dbc": str(dbc_path),
            "dbc_sha256": file_sha256(dbc_path),
            "fault_policy": {
                "stale_cycles": service.config.stale_cycles,
                "hold_time_s": service.config.hold_time_s,
                "neutral_band_rad_s": service.config.neutral_band_rad_s,
                # last fresh input frame -> neutral VALVE_CMD, at most (and the limit)
                "fault_reaction": service.fault_reaction.as_dict(),
            },
            **(extra or {}),
        }

    def on_tick(self, rec: TickRecord) -> None:
        """Hand one tick over (the 200 Hz path: no JSON, no dict built here; the publisher's
        thread builds the record; the reject and clip counters are read there, a few
        milliseconds later at most)."""
        if not self.enabled:
            return
        t_wall = time.time()
        svc = self.service

        def build() -> dict[str, Any]:
            return make_record(
                rec.seq, rec.t_mono, t_wall, rec.state, rec.measurement, rec.command,
                rec.lateness_s, rec.compute_s,
                svc.codec.reject_totals() if svc is not None else {}, 0,
                svc.codec.clipped_total if svc is not None else 0,
            )

        self.publisher.publish_lazy(TelemetryPublisher.TELEMETRY, build)

    def on_event(self, kind: str, fields: dict) -> None:
        svc = self.service
        if kind == "stop" and svc is not None and self.enabled:
            # the seq of the last tick record (seq counts ticks from 0): a recorder stops
            # once it has it (hil.telemetry.recorder)
            ticks = svc.stats.ticks
            fields = {**fields, "last_seq": ticks - 1 if ticks > 0 else None}
        self.publisher.publish_event(kind, **fields)

    def status(self) -> dict[str, Any]:
        svc = self.service
        if svc is None:
            return {"state": STARTING_STATE}
        st = svc.stats
        return {
            "state": svc.state.name,
            "reason": svc.reason,
            "faults": frames.fault_list(svc.faults),
            # the test-bench switch: the fault reaction time may exceed the safety limit
            "test_slow_fault_reaction": svc.config.test_slow_fault_reaction,
            # the CAN interface and the J1939 network: CAN state, TEC/REC, error frames by
            # class, full-queue sends, foreign-source inputs, the address (CTRL_HEALTH)
            "health": svc.health.as_dict(),
            "loop_delay": {
                "long_delay_gains": svc.delay.long_delay,
                "estimate_ms": svc.delay.estimate_s * 1e3,
                "margin_ms": svc.config.delay_margin_ms,
                "switches": svc.delay.switches,
                **{f"estimate_{k}": v for k, v in svc.delay.hist.summary_ms().items()},
            },
            "uptime_s": time.monotonic() - self.started,
            "config": self.config,
            "versions": self.versions,
            "counters": {
                "ticks": st.ticks, "overruns": st.overruns,
                "missed_deadlines": st.missed_deadlines, "step_errors": svc.step_errors,
                "max_lateness_s": st.max_lateness_s, "max_compute_s": st.max_compute_s,
                "lateness": st.lateness.summary_ms(), "compute": st.compute.summary_ms(),
                "sample_to_command": st.set_to_send.summary_ms(),
                "send_errors": svc.send_errors,
                "pressure_limited": svc.limiter.active,
                "frames_sent": dict(svc.sent), "frames_accepted": dict(svc.codec.accepted),
                "frames_rejected": svc.codec.reject_totals(),
                "frames_clipped": svc.codec.clip_totals(),
                "cmd_clipped": svc.cmd_clipped,
                "telemetry_dropped": self.publisher.dropped,
            },
            **self._extras(),
        }

    def _extras(self) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for extra in self.extras:
            try:
                out.update(extra())
            except Exception as exc:  # noqa: BLE001 - a status field must not kill the status
                out.setdefault("errors", []).append(str(exc))
        return out

    def close(self) -> None:
        self.publisher.close()


def service_telemetry(opts: ZenohOptions, machine_id: str, enabled: bool,
                      fallback_listen: str | None = None) -> tuple[ServiceTelemetry, str]:
    """A :class:`ServiceTelemetry` for ``opts`` (``NullPublisher`` when disabled) and a
    description of its endpoint."""
    if not enabled:
        return ServiceTelemetry(NullPublisher()), "off"
    holder: list[ServiceTelemetry] = []
    pub, where = open_publisher(
        opts, machine_id,
        status=lambda: holder[0].status() if holder else {"state": STARTING_STATE},
        fallback_listen=fallback_listen)
    tel = ServiceTelemetry(pub)
    holder.append(tel)
    return tel, where


def truth_publisher(opts: ZenohOptions, machine_id: str, session: Any = None
                    ) -> PlantTruthPublisher:
    """The emulator's ``plant/truth`` publisher on ``session`` (or a session opened from
    ``opts``, owned by the publisher)."""
    if session is None:
        import zenoh

        try:
            session = zenoh.open(build_config(opts))
        except Exception as exc:  # noqa: BLE001
            raise TelemetryError(f"cannot open the Zenoh session ({exc}); check the "
                                 "--zenoh-* options or leave them out") from None
    return PlantTruthPublisher(session, machine_id, owns_session=True)


def truth_record(tr: Any, scenario: str) -> dict[str, Any]:
    """The plant's ground truth for ``swing-hil/<id>/plant/truth`` (units: Table 1)."""
    return {
        "t": tr.t, "t_mono": time.monotonic(), "scenario": scenario, "m_L": tr.m_L,
        "beta_e": tr.beta_e, "alpha": tr.alpha, "T_g": tr.T_g, "I": tr.I, "omega": tr.omega,
        "theta": tr.theta, "p1": tr.p1, "p2": tr.p2, "x_v": tr.x_v, "x_cmd": tr.x_cmd,
        "Q1": tr.Q1, "Q2": tr.Q2, "Q_L": tr.Q_L, "relief_open": bool(tr.relief_open),
    }


def print_endpoint(where: str, machine_id: str) -> None:
    print(f"telemetry: zenoh {where}, keys swing-hil/{machine_id}/controller/"
          "{telemetry,events,status}; watch it with: hil telemetry watch --connect "
          + (where.split()[-1] if where.startswith("listen") else "<endpoint>"),
          file=sys.stderr)

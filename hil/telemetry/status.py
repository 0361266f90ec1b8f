"""``hil telemetry status``: one query of ``.../controller/status``, with a timeout; every
answer is reported with the session that sent it, and two answers for one machine are an
error (someone else claims to be its controller; docs/telemetry.md: loopback is not a trust
boundary).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from typing import Any

from hil.telemetry.publisher import TelemetryPublisher, key_for
from hil.telemetry.tool_session import open_tool_session
from hil.telemetry.wire import TelemetryToolError, short_zid
from hil.telemetry.zenoh_config import ZenohOptions


@dataclass
class StatusReply:
    """One answer to a status query and the session that sent it."""

    source: str | None  #: the replying session's zid (Zenoh's replier id), None if unknown
    doc: dict[str, Any] | None  #: the status document (None for an error or bad answer)
    error: str | None = None  #: what was wrong with the answer

    def describe(self) -> str:
        if self.doc is None:
            return f"session {short_zid(self.source)}: {self.error}"
        claimed = (self.doc.get("session") or {}).get("zid")
        note = "" if not claimed or claimed == self.source else (
            f", claims session {short_zid(claimed)}")
        return (f"session {short_zid(self.source)} (state {self.doc.get('state', '?')}, "
                f"machine {self.doc.get('machine_id', '?')}{note})")


def _replier(reply: Any) -> str | None:
    try:
        rid = reply.replier_id
        return str(rid.zid) if rid is not None else None
    except Exception:  # noqa: BLE001 - unstable API
        return None


#: after the first queryable matches, give the session this long to learn of others [s]
STATUS_SETTLE_S = 1.0


def query_status_replies(session: Any, machine_id: str, timeout_s: float, *,
                         wait_for_match: bool = True,
                         settle_s: float = STATUS_SETTLE_S) -> list[StatusReply]:
    """Every answer to one query of ``swing-hil/<id>/controller/status`` (all queryables,
    no consolidation: nobody's answer hides another's), each with its source. With
    ``wait_for_match`` (a fresh session) it waits for a matching queryable and then
    ``settle_s`` more, so that the routes to every other one are known too."""
    import zenoh

    key = key_for(machine_id, TelemetryPublisher.STATUS)
    deadline = time.monotonic() + timeout_s
    querier = session.declare_querier(key, timeout=timeout_s,
                                      target=zenoh.QueryTarget.ALL,
                                      consolidation=zenoh.ConsolidationMode.NONE)
    out: list[StatusReply] = []
    try:
        while wait_for_match and not querier.matching_status.matching and \
                time.monotonic() < deadline:
            time.sleep(0.01)
        if not querier.matching_status.matching:
            return out
        if wait_for_match and settle_s > 0:
            time.sleep(min(settle_s, max(0.0, deadline - time.monotonic())))
        for reply in querier.get():
            src = _replier(reply)
            if reply.ok is not None:
                try:
                    doc = json.loads(reply.ok.payload.to_string())
                except ValueError as exc:
                    out.append(StatusReply(src, None, f"the answer is not JSON: {exc}"))
                    continue
                if not isinstance(doc, dict):
                    out.append(StatusReply(src, None, "the answer is not a JSON object"))
                    continue
                out.append(StatusReply(src, doc))
            elif reply.err is not None:
                out.append(StatusReply(src, None, "answered with an error: "
                                       + reply.err.payload.to_string()))
    finally:
        querier.undeclare()
    return out


def query_status_on(session: Any, machine_id: str, timeout_s: float) -> dict[str, Any]:
    """The status document of ``machine_id`` on an open session (waits for a match).

    Raises :class:`TelemetryToolError` when nobody answers, when the one answer is an error,
    and when more than one session answers (naming each): two answers for one machine mean
    someone else claims to be its controller."""
    key = key_for(machine_id, TelemetryPublisher.STATUS)
    replies = query_status_replies(session, machine_id, timeout_s)
    if not replies:
        raise TelemetryToolError(
            f"no answer on {key} within {timeout_s:g} s: is the controller running with "
            "telemetry on, reachable through the endpoint given, with this --machine-id?")
    if len(replies) > 1:
        raise TelemetryToolError(
            f"{len(replies)} answers on {key}: " + "; ".join(r.describe() for r in replies)
            + ": more than one session answers for this machine (someone else claims to be "
            "its controller); run the controller with the secure profile (docs/telemetry.md)")
    reply = replies[0]
    if reply.doc is None:
        raise TelemetryToolError(f"{key}: {reply.describe()}")
    doc = dict(reply.doc)
    doc.setdefault("session", {})
    if isinstance(doc["session"], dict):
        doc["session"] = {**doc["session"], "replier_zid": reply.source}
    return doc


def query_status(opts: ZenohOptions, machine_id: str, timeout_s: float = 3.0) -> dict[str, Any]:
    """Open a session, query the status once, close; raises TelemetryToolError if no answer
    or more than one (see :func:`query_status_on`)."""
    session = open_tool_session(opts)
    try:
        return query_status_on(session, machine_id, timeout_s)
    finally:
        session.close()


def render_status(doc: dict[str, Any]) -> Any:
    """A rich renderable (a tree) of a status document."""
    from rich.tree import Tree

    tree = Tree(f"[bold]swing-hil {doc.get('machine_id', '?')}[/bold]  "
                f"state: [bold]{doc.get('state', '?')}[/bold]")

    def add(node: Any, value: Any) -> None:
        for k, v in value.items():
            if isinstance(v, dict):
                add(node.add(f"[cyan]{k}[/cyan]"), v)
            else:
                node.add(f"[cyan]{k}[/cyan]: {v}")

    add(tree, {k: v for k, v in doc.items() if k not in ("machine_id", "state")})
    return tree

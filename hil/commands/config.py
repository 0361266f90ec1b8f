"""``hil config check FILE``: validate a gateway configuration (or service settings) file and
print the effective configuration (hil/deploy/gateway.py)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("config", help="check a controller gateway configuration file")
    csub = p.add_subparsers(dest="config_command", metavar="TOOL")
    p.set_defaults(func=lambda args: (p.print_help(), 0)[1])
    c = csub.add_parser(
        "check", help="validate FILE and print the effective configuration",
        description="Reads FILE (deploy/gateway.toml or hil/configs/service.toml) the way "
        "hil controller --config FILE does: every key known, every number finite and in "
        "range, the DBC against its sha256, the parameter set with its overrides, the CAN "
        "log's format and the Zenoh configuration; prints the effective configuration "
        "(defaults filled in). Exit 0 if valid, 2 with one line naming the file and key if "
        "not. The bus and Zenoh are not opened. A gateway configuration whose loop would run "
        "without its real-time set-up ([realtime] priority 0, cpu -1, lock_memory false) "
        "gets a warning line each (exit 0; with --strict exit 1).")
    c.add_argument("file", type=Path, metavar="FILE", help="the configuration file (TOML)")
    c.add_argument("--json", action="store_true", help="print the configuration as JSON")
    c.add_argument("--strict", action="store_true",
                   help="exit 1 when there is a warning (a gateway without real-time set-up)")
    c.set_defaults(func=cmd_check)


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if v is None:
        return '""'
    return json.dumps(str(v))


def render_toml(doc: dict[str, Any]) -> str:
    """The effective configuration as TOML text (tables of scalars and lists)."""
    lines: list[str] = []
    for section, body in doc.items():
        tables = {k: v for k, v in body.items() if isinstance(v, dict)}
        lines.append(f"[{section}]")
        lines.extend(f"{k} = {_toml_value(v)}" for k, v in body.items()
                     if not isinstance(v, dict))
        for k, v in tables.items():
            lines.append(f"\n[{section}.{k}]")
            lines.extend(f"{kk} = {_toml_value(vv)}" for kk, vv in v.items())
        lines.append("")
    return "\n".join(lines)


def realtime_warnings(cfg: Any) -> list[str]:
    """One line per real-time set-up a gateway configuration leaves off (its [realtime]
    section; deploy/gateway.toml sets all three, docs/first-machine.md says why); none for a
    service settings file (a lab run on a workstation)."""
    if not cfg.is_gateway:
        return []
    svc = cfg.service_config()
    where = str(cfg.path or "configuration")
    out = []
    if svc.realtime_priority == 0:
        out.append(f"{where}: realtime.priority = 0: the tick thread runs without SCHED_FIFO, "
                   "so any other process can delay a tick (set e.g. 80, as deploy/gateway.toml)")
    if svc.cpu < 0:
        out.append(f"{where}: realtime.cpu = -1: the tick thread is not pinned to a CPU (set "
                   "the isolated CPU, e.g. 1, as deploy/gateway.toml)")
    if not svc.lock_memory:
        out.append(f"{where}: realtime.lock_memory = false: a page fault can stall a tick "
                   "(set true, as deploy/gateway.toml)")
    return out


def cmd_check(args: argparse.Namespace) -> int:
    from hil.deploy.gateway import check_gateway_config, load_gateway_config

    cfg = load_gateway_config(args.file)
    notes = check_gateway_config(cfg)
    doc = cfg.effective()
    if args.json:
        print(json.dumps(doc, indent=2))
    else:
        kind = "gateway configuration" if cfg.is_gateway else "service settings"
        print(f"# {args.file}: valid {kind}; the effective configuration:")
        print(render_toml(doc), end="")
    for note in notes:
        print(f"note: {note}", file=sys.stderr)
    warnings = realtime_warnings(cfg)
    for warning in warnings:
        print(f"warning: {warning}", file=sys.stderr)
    return 1 if warnings and args.strict else 0

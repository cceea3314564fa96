"""``bite deploy check``: refuse a zenoh config that is not fit for a lab network.

The file is read with zenoh's own parser (so a key zenoh does not know is refused too), then each
setting below is checked; every problem is reported, with the key it concerns.
"""

from __future__ import annotations

import json
import os
from typing import Any

import zenoh

from .diagnose import clean

__all__ = ["LIMIT_MESSAGE_SIZE", "lint_config"]

LIMIT_MESSAGE_SIZE = 16 * 1024 * 1024  # above this a message size counts as unbounded


def _get(cfg: zenoh.Config, key: str) -> Any:
    try:
        return json.loads(cfg.get_json(key))
    except (zenoh.ZError, ValueError):
        return None


def lint_config(path: str) -> list[str]:
    """Every insecure setting of the config at ``path`` (an empty list: fit for a lab)."""
    if not os.path.isfile(path):
        return [f"no such file: {path}"]
    try:
        cfg = zenoh.Config.from_file(path)
    except zenoh.ZError as exc:
        return [f"not a valid zenoh config: {clean(exc)}"]
    problems = []
    if _get(cfg, "scouting/multicast/enabled") is not False:
        problems.append("scouting/multicast/enabled: multicast scouting is on (strangers on the LAN find the router)")
    listen = _get(cfg, "listen/endpoints") or []
    if isinstance(listen, dict):  # per-mode form
        listen = [e for v in listen.values() for e in (v or [])]
    if not listen:
        problems.append("listen/endpoints: no explicit listener (zenoh's default is plain TCP on every interface)")
    for ep in listen:
        if not str(ep).startswith(("tls/", "quic/")):
            problems.append(f"listen/endpoints: {ep} is not encrypted (use tls/...)")
    if _get(cfg, "transport/link/tls/enable_mtls") is not True:
        problems.append("transport/link/tls/enable_mtls: clients are not asked for a certificate (mutual TLS is off)")
    acl = _get(cfg, "access_control") or {}
    if not acl.get("enabled"):
        problems.append("access_control/enabled: no access control (every client may publish and subscribe anywhere)")
    elif str(acl.get("default_permission", "")).lower() != "deny":
        problems.append("access_control/default_permission: not deny (what no rule names is allowed)")
    for s in acl.get("subjects") or []:
        names = [*(s.get("cert_common_names") or []), *(s.get("usernames") or [])]
        if not names or any("*" in str(n) for n in names):
            problems.append(f"access_control/subjects/{s.get('id', '?')}: wildcard subject (matches any client)")
    for rule in acl.get("rules") or []:
        for ke in rule.get("key_exprs") or []:
            if (
                rule.get("permission") == "allow"
                and "ingress" in (rule.get("flows") or [])
                and str(ke) in ("**", "*/**")
            ):
                problems.append(f"access_control/rules/{rule.get('id', '?')}: allows everything ({ke})")
    problems += _silent_publishers(acl)
    size = _get(cfg, "transport/link/rx/max_message_size")
    if not isinstance(size, int) or size > LIMIT_MESSAGE_SIZE:
        problems.append(
            f"transport/link/rx/max_message_size: message size unbounded ({size}; set at most {LIMIT_MESSAGE_SIZE})"
        )
    return problems


def _silent_publishers(acl: dict[str, Any]) -> list[str]:
    """Policies that let their subjects put but not learn who subscribes: a zenoh publisher puts
    only once the router has declared a matching subscriber to it (egress declare_subscriber), so
    under such a policy a robot's states, decision records and informs would never leave it."""
    rules = {r.get("id"): r for r in acl.get("rules") or [] if r.get("permission") == "allow"}

    def allows(rule_ids: list[str], message: str, flow: str) -> bool:
        return any(
            message in (rules[i].get("messages") or []) and flow in (rules[i].get("flows") or ["ingress", "egress"])
            for i in rule_ids
            if i in rules
        )

    out = []
    for n, policy in enumerate(acl.get("policies") or []):
        ids = list(policy.get("rules") or [])
        if allows(ids, "put", "ingress") and not allows(ids, "declare_subscriber", "egress"):
            who = ",".join(policy.get("subjects") or []) or str(n)
            out.append(
                f"access_control/policies/{who}: its subjects may put but never hear of a subscriber "
                "(no egress declare_subscriber rule), so what they send through publishers goes nowhere"
            )
    return out

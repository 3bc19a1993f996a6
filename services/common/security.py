"""Who may do what on the Zenoh network: mutual TLS principals and the routers' access control.

Every process and every router has a certificate signed by the system's CA (``deploy/make-certs.sh``);
its common name is its *principal*: the process's name in ``deploy/system.toml`` (``vision``,
``motion``, ``sim`` for the camera and arm drivers, ...), ``router-<machine>``, ``operator`` (the
person's CLI and GUI) and ``viewer`` (a read-only screen). Routers listen on ``tls/`` only and ask
every peer for its certificate (``enable_mtls``): a peer without one never gets a session. Each
router then applies the ACL that :func:`access_control` derives from system.toml, by certificate
common name, with everything not allowed denied:

* a process may declare queryables, answer queries and hold liveliness tokens only under the
  service names it ``holds`` (its own ``health`` and ``alive`` included), and publish only its
  held services' topics (``sim`` alone publishes ``arm/state`` and camera frames);
* it may query only what it ``calls`` in system.toml (motion: ``arm/command``; the orchestrator:
  motion, vision, detect, refine, the camera) plus every service's ``health``;
* the operator may query every service but the arm (only motion commands it) and, of motion, only
  ``view``, ``assist`` and ``stop`` (grasps are executed by the orchestrator after the operator's
  confirm); it publishes ``motion/teleop`` and reads the routers' admin space; nobody else does;
* the viewer may subscribe to the orchestrator's events and camera frames and query health;
* the other router of the system is trusted with everything under ``hitl/`` (it enforces the
  same ACL on its own peers).

Plain TCP without certificates (``hitl demo``, the tests, ``hitl router`` on deploy/router.json5)
remains for development on one machine; :func:`warn_if_plain` says so when a process starts.
"""
from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Mapping, Protocol, Sequence

import zenoh

from schemas import keys

log = logging.getLogger("hitl.security")

#: Principals that are not processes of system.toml.
OPERATOR = "operator"
VIEWER = "viewer"
#: The key expression (relative to ``hitl/<robot>/``) of every service's health query.
HEALTH = "*/health"
#: Topics a process publishes although they live under another service's name: the operator's
#: three inputs of sec. 7.2 go to motion.
OPERATOR_PUBLISHES = (keys.MOTION_TELEOP,)
#: Services the operator may not call at will: the arm (only motion commands it) and motion, of
#: which it may use only what the CLI's snapshot, teleop and release need (grasps are executed by the
#: orchestrator, after the operator's confirm).
NOT_FOR_OPERATOR = (keys.ARM_COMMAND.service, keys.MOTION_EXECUTE.service)
OPERATOR_MOTION = tuple(f"{q.service}/{q.name}" for q in (keys.MOTION_VIEW, keys.MOTION_ASSIST, keys.MOTION_STOP,
                                                                 keys.MOTION_RELEASE))
#: What the viewer may read (relative to ``hitl/<robot>/``).
VIEWER_READS = (f"{keys.ORCHESTRATOR_EVENTS.service}/{keys.ORCHESTRATOR_EVENTS.name}", "camera/*/rgbd")

_ALL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                 "liveliness_token", "liveliness_query", "declare_liveliness_subscriber"]
_READ = ["declare_subscriber", "liveliness_query", "declare_liveliness_subscriber"]
ADMIN_SPACE = "@/**"


class _Process(Protocol):
    holds: Sequence[str]
    calls: Sequence[str]


def router_principal(machine: str) -> str:
    return f"router-{machine}"


def principals(processes: Mapping[str, _Process], machines: Iterable[str]) -> list[str]:
    """Every certificate common name the system knows: what deploy/make-certs.sh makes."""
    return [*processes, OPERATOR, VIEWER, *(router_principal(m) for m in machines)]


def _under(relative: Iterable[str]) -> list[str]:
    return [f"{keys.PREFIX}/*/{k}" for k in relative]


def access_control(processes: Mapping[str, _Process], machines: Iterable[str]) -> dict:
    """The routers' ``access_control`` config: one subject per principal, deny by default."""
    rules: list[dict] = []
    subjects: list[dict] = []
    policies: list[dict] = []

    def rule(rid: str, messages: list[str], flows: list[str], key_exprs: list[str]) -> str:
        rules.append({"id": rid, "messages": messages, "flows": flows, "permission": "allow", "key_exprs": key_exprs})
        return rid

    def grant(principal: str, rule_ids: list[str]) -> None:
        subjects.append({"id": principal, "cert_common_names": [principal]})
        policies.append({"id": principal, "rules": rule_ids, "subjects": [principal]})

    # What a router may send to anyone it trusts with the full key space (the viewer gets less).
    everything_out = rule("receive-all", _ALL_MESSAGES, ["egress"], [f"{keys.PREFIX}/**"])
    read = rule("read-all", _READ, ["ingress"], [f"{keys.PREFIX}/**"])
    health = rule("query-health", ["query"], ["ingress"], _under([HEALTH]))
    for name, process in processes.items():
        held = list(process.holds)
        own = [rule(f"{name}-serve", ["declare_queryable", "reply"], ["ingress"], _under(f"{h}/**" for h in held)),
               rule(f"{name}-token", ["liveliness_token"], ["ingress"], [f"{keys.PREFIX}/*/{h}/alive" for h in held])]
        topics = [t for t in keys.TOPICS if t.service in held and t not in OPERATOR_PUBLISHES]
        if topics:
            own.append(rule(f"{name}-publish", ["put", "delete"], ["ingress"],
                            _under(f"{t.service}/{t.name}" for t in topics)))
        if process.calls:
            own.append(rule(f"{name}-calls", ["query"], ["ingress"], _under(process.calls)))
        grant(name, own + [read, health, everything_out])
    services = sorted({h for p in processes.values() for h in p.holds})
    grant(OPERATOR, [
        rule("operator-calls", ["query"], ["ingress"],
             _under([*(f"{s}/**" for s in services if s not in NOT_FOR_OPERATOR), *OPERATOR_MOTION])),
        rule("operator-publish", ["put", "delete"], ["ingress"], _under(f"{t.service}/{t.name}" for t in OPERATOR_PUBLISHES)),
        rule("operator-admin", ["query", "reply"], ["ingress", "egress"], [ADMIN_SPACE]),
        read, health, everything_out])
    grant(VIEWER, [
        rule("viewer-subscribe", ["declare_subscriber"], ["ingress"], _under(VIEWER_READS)),
        rule("viewer-receive", ["put", "delete"], ["egress"], _under(VIEWER_READS)),
        rule("viewer-health-replies", ["reply"], ["egress"], _under([HEALTH])),
        health])
    # The other routers: everything under hitl/ both ways (each one filters its own peers), and the
    # admin space, which only an operator's query can have been let into.
    peer = rule("router-link", _ALL_MESSAGES, ["ingress", "egress"], [f"{keys.PREFIX}/**"])
    peer_admin = rule("router-admin", ["query", "reply"], ["ingress", "egress"], [ADMIN_SPACE])
    routers = [router_principal(m) for m in machines]
    subjects.append({"id": "routers", "cert_common_names": routers})
    policies.append({"id": "routers", "rules": [peer, peer_admin], "subjects": ["routers"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


@dataclass(frozen=True)
class Credentials:
    """Where a principal's certificate and key live (the folder deploy/make-certs.sh writes)."""

    pki_dir: Path
    principal: str

    @property
    def ca(self) -> Path:
        return self.pki_dir / "ca.crt"

    @property
    def certificate(self) -> Path:
        return self.pki_dir / f"{self.principal}.crt"

    @property
    def key(self) -> Path:
        return self.pki_dir / f"{self.principal}.key"

    def check(self) -> None:
        for path in (self.ca, self.certificate, self.key):
            if not path.is_file():
                raise FileNotFoundError(f"{path} is missing: make the certificates with deploy/make-certs.sh "
                                        f"{self.pki_dir}")

    def tls_config(self, *, listen: bool) -> dict:
        """``transport/link/tls``: mutual TLS, our CA only; a router also listens with this certificate."""
        self.check()
        tls = {"root_ca_certificate": str(self.ca.resolve()), "enable_mtls": True,
               "connect_certificate": str(self.certificate.resolve()),
               "connect_private_key": str(self.key.resolve()),
               # A link whose peer's certificate expired closes: the CA's word has a date on it.
               "close_link_on_expiration": True}
        if listen:
            tls |= {"listen_certificate": str(self.certificate.resolve()), "listen_private_key": str(self.key.resolve())}
        return tls

    def apply(self, conf: zenoh.Config, *, listen: bool = False) -> None:
        conf.insert_json5("transport/link/tls", json.dumps(self.tls_config(listen=listen)))


def plain_endpoints(conf: zenoh.Config) -> list[str]:
    """The configured endpoints that carry no TLS (``tcp/``, ``udp/``, ...)."""
    found = []
    mode = json.loads(conf.get_json("mode") or '"peer"') or "peer"
    for path in ("connect/endpoints", "listen/endpoints"):
        if mode == "client" and path.startswith("listen"):
            continue  # a client listens on nothing, whatever the per-mode defaults say
        try:
            value = json.loads(conf.get_json(path))
        except Exception:  # an unset key
            continue
        if isinstance(value, dict):  # per-mode endpoints: this mode's
            value = value.get(mode) or []
        found += [e for e in value or [] if not str(e).startswith(("tls/", "quic/"))]
    return found


def warn_if_plain(conf: zenoh.Config, who: str) -> bool:
    """Log a warning when ``conf`` talks over plain links: development mode, no authentication."""
    plain = plain_endpoints(conf)
    if plain:
        log.warning("%s: PLAIN MODE (development only): %s without TLS or certificates; anyone who reaches "
                    "these endpoints may command the arm. Use the mTLS deploy (deploy/README.md) on a robot.",
                    who, ", ".join(plain))
    return bool(plain)

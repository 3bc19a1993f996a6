"""The one description of the system, ``deploy/system.toml``: machines, services, settings files.

``hitl demo`` takes its process list from it; each machine's ``deploy/<machine>/supervisord.conf``
is rendered from it (``python -m services.orchestrator.system``, i.e. ``make supervisord``; a test
fails when a checked-in config differs from the rendering); tests/deploy checks the workflow's
required services and ``schemas.keys.SERVICES`` against it.
"""
from __future__ import annotations

import argparse
import re
import sys
import tomllib
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from schemas.keys import check_chunk
from services.common.security import router_principal

DEPLOY_DIR = Path(__file__).resolve().parents[2] / "deploy"
SYSTEM_FILE = DEPLOY_DIR / "system.toml"

#: ``$NAME`` in system.toml: a variable of the machine's machine.env, filled in by supervisord.
_VARIABLE = re.compile(r"\$([A-Z][A-Z0-9_]*)")


class SystemDescriptionError(ValueError):
    """deploy/system.toml cannot be read or does not describe a consistent system."""


class _Entry(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Machine(_Entry):
    description: str
    router_config: str
    """The router's JSON5 config, relative to deploy/."""
    listen: tuple[str, ...]
    """Endpoints the router listens on."""
    connect: tuple[str, ...] = ()
    """Other machines' routers this one dials."""


class ServiceEntry(_Entry):
    description: str
    module: str
    args: tuple[str, ...] = ()
    """Arguments after the module (``serve`` for the simulated world)."""
    machine: str
    holds: tuple[str, ...]
    """Service names the process serves (its liveliness tokens)."""
    needs: tuple[str, ...] = ()
    """Services that must be alive for it to do its job."""
    calls: tuple[str, ...] = ()
    """Query keys it may send, relative to ``hitl/<robot>/`` (``motion/execute``, ``camera/*/capture``):
    the routers' ACL allows it these and every service's health, nothing else (services/common/security.py)."""
    settings: tuple[str, ...] = Field(min_length=1)
    """Its settings files, relative to deploy/, in the order they are read (a later one's values win):
    the robot's own (``arm.toml``, for every service that checks arm poses) before the service's."""

    @property
    def settings_paths(self) -> list[Path]:
        return [DEPLOY_DIR / s for s in self.settings]

    def module_args(self) -> list[str]:
        """What follows ``python -m``: the module, its arguments and its settings files."""
        return [self.module, *self.args, *(a for p in self.settings_paths for a in ("--settings", str(p)))]


class System(_Entry):
    machines: dict[str, Machine]
    services: dict[str, ServiceEntry]

    @model_validator(mode="after")
    def _consistent(self) -> "System":
        held: dict[str, str] = {}
        for name, entry in self.services.items():
            if entry.machine not in self.machines:
                raise ValueError(f"services.{name}.machine: no machine {entry.machine!r} (known: {', '.join(self.machines)})")
            for service in entry.holds:
                check_chunk(service, f"services.{name}.holds")
                if service in held:
                    raise ValueError(f"services.{name}.holds: {service!r} is held by {held[service]!r} too")
                held[service] = name
        for name, entry in self.services.items():
            unknown = sorted(c for c in entry.calls if c.split("/")[0] not in held)
            if unknown:
                raise ValueError(f"services.{name}.calls: nothing holds {', '.join(unknown)}")
            missing = sorted(set(entry.needs) - set(held))
            if missing:
                raise ValueError(f"services.{name}.needs: nothing holds {', '.join(missing)}")
        return self

    def held(self) -> set[str]:
        """Every service name some process holds."""
        return {s for entry in self.services.values() for s in entry.holds}

    def on(self, machine: str) -> dict[str, ServiceEntry]:
        return {name: e for name, e in self.services.items() if e.machine == machine}


def load_system(path: Path = SYSTEM_FILE) -> System:
    try:
        data = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise SystemDescriptionError(f"cannot read {path}: {exc}") from None
    try:
        return System.model_validate(data)
    except ValidationError as exc:
        problems = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in exc.errors())
        raise SystemDescriptionError(f"{path}: {problems}") from None


# --- supervisord -------------------------------------------------------------------------------------

_PROGRAM_TAIL = """priority={priority}
autorestart=true
startsecs=2
startretries=20
stopsignal=TERM
stopwaitsecs=5
redirect_stderr=true
stdout_logfile=%(ENV_HITL_RUN_DIR)s/{name}.log
"""


def _env(text: str) -> str:
    return _VARIABLE.sub(r"%(ENV_\1)s", text)


def render_supervisord(system: System, machine: str) -> str:
    """The supervisord config of one machine: its router, then each of its services."""
    m = system.machines[machine]
    router = [f"%(ENV_HITL_BIN)s/hitl router --config %(ENV_HITL_REPO)s/deploy/{m.router_config}"]
    router += [f"--listen {_env(e)}" for e in m.listen] + [f"--connect {_env(e)}" for e in m.connect]
    # Mutual TLS and the ACL derived from this file (services/common/security.py), on by default.
    router += [f"--tls %(ENV_HITL_PKI)s --principal {router_principal(machine)} --acl %(ENV_HITL_REPO)s/deploy/system.toml"]
    out = [f"; {m.description}.",
           "; GENERATED from deploy/system.toml by `make supervisord`: edit that file, not this one.",
           "; Started by deploy/supervise.sh, which sets the HITL_* variables (machine.env, paths of this checkout).",
           f"""[supervisord]
logfile=%(ENV_HITL_RUN_DIR)s/supervisord.log
pidfile=%(ENV_HITL_RUN_DIR)s/supervisord.pid
childlogdir=%(ENV_HITL_RUN_DIR)s
directory=%(ENV_HITL_REPO)s
identifier=hitl-{machine}

[unix_http_server]
file=%(ENV_HITL_RUN_DIR)s/supervisor.sock

[supervisorctl]
serverurl=unix://%(ENV_HITL_RUN_DIR)s/supervisor.sock

[rpcinterface:supervisor]
supervisor.rpcinterface_factory = supervisor.rpcinterface:make_main_rpcinterface

; Every program restarts when it dies; a program that fails to stay up for startsecs is retried
; startretries times with a growing delay (supervisord's backoff: 1 s, 2 s, 3 s, ...).
[program:router]
command={' '.join(router)}
""" + _PROGRAM_TAIL.format(priority=10, name="router")]
    for name, entry in system.on(machine).items():
        command = (f"%(ENV_HITL_BIN)s/python -m {' '.join([entry.module, *entry.args])} --connect %(ENV_HITL_ROUTER)s "
                   + "".join(f"--settings %(ENV_HITL_REPO)s/deploy/{f} " for f in entry.settings)
                   + f"--set robot=%(ENV_HITL_ROBOT)s --tls %(ENV_HITL_PKI)s --principal {name}")
        out.append(f"; {name}: {entry.description}\n[program:{name}]\ncommand={command}\n"
                   + _PROGRAM_TAIL.format(priority=20, name=name))
    return "\n".join(out)


def supervisord_path(machine: str) -> Path:
    return DEPLOY_DIR / machine / "supervisord.conf"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m services.orchestrator.system",
                                     description="Write each machine's supervisord config from deploy/system.toml.")
    parser.add_argument("--check", action="store_true", help="only say which configs are stale (exit 1 if any)")
    args = parser.parse_args(argv)
    try:
        system = load_system()
    except SystemDescriptionError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    stale = []
    for machine in system.machines:
        path, text = supervisord_path(machine), render_supervisord(system, machine)
        if not path.exists() or path.read_text() != text:
            stale.append(path)
            if not args.check:
                path.write_text(text)
    for path in stale:
        print(f"{'stale' if args.check else 'wrote'} {path.relative_to(DEPLOY_DIR.parent)}")
    return 1 if args.check and stale else 0


if __name__ == "__main__":
    sys.exit(main())

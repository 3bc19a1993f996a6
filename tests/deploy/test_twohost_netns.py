"""The two routers in two network namespaces, linked over mTLS, tried from a third (fast part of
``make test-twohost``, which also runs both supervisors and every attack: deploy/twohost.py).

Needs root and ``ip netns``; skipped elsewhere with the reason."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest

from tests.conftest import REPO

sys.path.insert(0, str(REPO / "deploy"))
import twohost  # noqa: E402  (deploy/twohost.py: the namespaces, addresses and attacks)

sys.path.pop(0)


def _netns_usable() -> str | None:
    if os.geteuid() != 0 or not shutil.which("ip"):
        return "needs root and iproute2 (ip netns)"
    if subprocess.run(["ip", "netns", "list"], capture_output=True).returncode != 0:
        return "ip netns does not work here"
    if any(ns in subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
           for ns in (twohost.GPU, twohost.WC, twohost.X)):
        return "the twohost namespaces exist already (make test-twohost running?)"
    return None


pytestmark = pytest.mark.skipif(_netns_usable() is not None, reason=str(_netns_usable()))

ENV = {**os.environ, "PYTHONPATH": str(REPO)}
PROBE = """
import json, sys, time, zenoh
from pathlib import Path
from services.common.config import client_of
from services.common.security import Credentials
pki, mode, attempts = Path(sys.argv[1]), sys.argv[2], json.loads(sys.argv[3])
KEY = "hitl/demo/motion/health"
for endpoint, principal in attempts:
    try:
        s = zenoh.open(client_of(endpoint, Credentials(pki, principal) if principal else None))
    except zenoh.ZError:
        print(json.dumps({"session": False}), flush=True); continue
    if mode == "serve":  # motion's health, until stdin closes
        q = s.declare_queryable(KEY, lambda query: query.reply(query.key_expr, b"ok"))
        print(json.dumps({"session": True}), flush=True); sys.stdin.read(); s.close(); break
    replies, deadline = [], time.monotonic() + (20 if mode == "call-soon" else 0)
    while True:
        replies = [r for r in s.get(KEY, timeout=2.0) if r.ok is not None]
        if replies or time.monotonic() > deadline:
            break
        time.sleep(0.2)
    print(json.dumps({"session": True, "replies": len(replies)}), flush=True)
    s.close()
"""


def probe(ns: str, pki, mode: str, attempts: list[tuple[str, str | None]]) -> list[dict]:
    out = subprocess.run(twohost.in_ns(ns, sys.executable, "-c", PROBE, str(pki), mode, json.dumps(attempts)),
                         env=ENV, capture_output=True, text=True, timeout=120)
    return [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]


def test_routers_link_over_mtls_across_namespaces_and_refuse_strangers(tmp_path):
    pki = tmp_path / "pki"
    subprocess.run(["bash", str(REPO / "deploy" / "make-certs.sh"), str(pki)], check=True, capture_output=True)
    routers: list[subprocess.Popen] = []
    twohost.net_up()
    try:
        for ns, machine, listen, connect in (
                (twohost.GPU, "gpu-box", f"tls/0.0.0.0:{twohost.GPU_PORT}", None),
                (twohost.WC, "wheelchair", f"tls/0.0.0.0:{twohost.WC_PORT}", f"tls/{twohost.GPU_IP}:{twohost.GPU_PORT}")):
            cmd = [sys.executable, "-m", "services.orchestrator.cli", "router",
                   "--config", str(REPO / "deploy" / machine / "router.json5"), "--listen", listen,
                   "--tls", str(pki), "--principal", f"router-{machine}", "--acl", str(REPO / "deploy" / "system.toml")]
            if connect:
                cmd += ["--connect", connect]
            proc = subprocess.Popen(twohost.in_ns(ns, *cmd), env=ENV, stdout=subprocess.PIPE,
                                    stderr=subprocess.STDOUT, text=True)
            routers.append(proc)
            assert "access control on" in proc.stdout.readline()
        # motion's health served on the GPU box, called by the orchestrator from the wheelchair: the link works.
        gpu, wc = f"tls/{twohost.GPU_IP}:{twohost.GPU_PORT}", f"tls/{twohost.WC_IP}:{twohost.WC_PORT}"
        server = subprocess.Popen(twohost.in_ns(twohost.GPU, sys.executable, "-c", PROBE, str(pki), "serve",
                                                json.dumps([[f"tls/127.0.0.1:{twohost.GPU_PORT}", "motion"]])),
                                  env=ENV, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        try:
            assert json.loads(server.stdout.readline()) == {"session": True}
            assert probe(twohost.WC, pki, "call-soon", [[f"tls/127.0.0.1:{twohost.WC_PORT}", "orchestrator"]]) == \
                [{"session": True, "replies": 1}]
            # From the stranger's network: the viewer may read health, across the link too; no
            # credentials, plain TCP or TLS without a certificate, get no session on either router.
            assert probe(twohost.X, pki, "call", [[wc, "viewer"], [gpu, None], [gpu.replace("tls/", "tcp/"), None],
                                                  [wc, None], [wc.replace("tls/", "tcp/"), None]]) == \
                [{"session": True, "replies": 1}] + [{"session": False}] * 4
        finally:
            server.stdin.close()
            server.wait(10)
    finally:
        for proc in routers:
            proc.terminate()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
        twohost.net_down()

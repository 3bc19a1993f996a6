"""Service processes and the ``hitl`` CLI over a real router, as an operator would use them."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import time

import zenoh

from schemas import keys
from services.common.config import client_of
from services.common.router import open_router
from tests.conftest import REPO, free_port, wait_for_token


def hitl(router: str, *args: str, timeout: float = 30) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "services.orchestrator.cli", *args]
    if args[0] in ("services", "call"):
        cmd += ["-e", router]
    return subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=timeout)


def test_services_lists_a_service_and_drops_it_within_a_second_of_sigkill(router, session, spawn):
    proc = spawn("refine")
    rows = json.loads(hitl(router, "services", "--json").stdout)
    refine = [r for r in rows if r["service"] == "refine"]
    assert refine and refine[0]["pid"] == proc.pid and refine[0]["version"] and refine[0]["machine"]
    assert refine[0]["uptime_s"] >= 0

    os.kill(proc.pid, signal.SIGKILL)
    gone_after_s = wait_for_token(session, keys.alive_key("demo", "refine"), present=False, timeout_s=1.0)
    assert gone_after_s < 1.0
    assert all(r["service"] != "refine" for r in json.loads(hitl(router, "services", "--json").stdout))


def test_service_exits_cleanly_on_sigterm(spawn):
    proc = spawn("vision")
    proc.send_signal(signal.SIGTERM)
    out, _ = proc.communicate(timeout=10)
    assert proc.returncode == 0, out
    assert "vision closed" in out


def test_call_prints_the_typed_reply(router, spawn):
    spawn("detect")
    result = hitl(router, "call", "detect/health", "--json", "{}")
    assert result.returncode == 0, result.stderr
    assert json.loads(result.stdout)["service"] == "detect"
    result = hitl(router, "call", "hitl/demo/detect/health")
    assert result.returncode == 0 and json.loads(result.stdout)["service"] == "detect"


def test_call_refuses_bad_input_before_sending(router):
    bad_json = hitl(router, "call", "detect/health", "--json", "{not json")
    assert bad_json.returncode == 2 and "error" in bad_json.stderr
    unknown_field = hitl(router, "call", "detect/health", "--json", '{"colour": 1}')
    assert unknown_field.returncode == 2 and "colour" in unknown_field.stderr
    unknown_key = hitl(router, "call", "detect/frobnicate")
    assert unknown_key.returncode == 2 and "known queries" in unknown_key.stderr


def test_call_to_a_dead_service_is_unavailable(router):
    result = hitl(router, "call", "motion/health", "--timeout", "20")
    assert result.returncode == 3 and "nobody serves" in result.stderr


def test_cli_without_a_router_says_so():
    result = subprocess.run([sys.executable, "-m", "services.orchestrator.cli", "services", "-e", "tcp/127.0.0.1:9"],
                            cwd=REPO, capture_output=True, text=True, timeout=30)
    assert result.returncode == 3 and "cannot reach" in result.stderr


def test_service_with_a_bad_setting_exits_with_a_clear_message():
    result = subprocess.run([sys.executable, "-m", "services.refine", "--set", "robot=has/slash"],
                            cwd=REPO, capture_output=True, text=True, timeout=30)
    assert result.returncode == 2 and "robot" in result.stderr and "has/slash" in result.stderr


def test_service_started_before_its_router_waits_for_it(tmp_path):
    """A machine's services may come up before its router: they wait instead of crashing."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen([sys.executable, "-m", "services.motion", "-e", endpoint], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        for line in proc.stdout:  # the service is trying to connect before the router exists
            if "opening its zenoh session" in line:
                break
        time.sleep(1.0)  # and keeps trying for a while
        assert proc.poll() is None
        with open_router(listen=[endpoint]):
            with zenoh.open(client_of(endpoint)) as s:
                wait_for_token(s, keys.alive_key("demo", "motion"), present=True, timeout_s=30)
            assert proc.poll() is None
    finally:
        proc.kill()
        proc.wait()

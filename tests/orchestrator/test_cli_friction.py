"""The CLI friction of issue 15, item 4, that needs no simulated world: where ``hitl demo --keep``'s
router listens, the teleop key list, and Zenoh's errors without Rust source paths."""
from __future__ import annotations

import socket
import subprocess
import sys

import pytest
import zenoh

from services.common.config import client_of
from services.common.router import locators
from services.common.zerror import zenoh_message
from services.orchestrator.demo import open_demo_router
from services.orchestrator.teleop import KEY_HOLD_S, KEYMAP, QUIT_KEYS, key_help
from tests.conftest import REPO, free_port


def test_a_kept_demo_listens_on_the_endpoint_the_other_commands_use():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router, line = open_demo_router(keep=True, preferred=endpoint)
    with router:
        assert locators(router) == [endpoint] and endpoint in line and "-e" not in line
        with zenoh.open(client_of(endpoint)):    # a command with that endpoint reaches it
            pass


def test_a_kept_demo_whose_port_is_taken_says_which_flag_the_other_commands_need():
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        busy = f"tcp/127.0.0.1:{taken.getsockname()[1]}"
        router, line = open_demo_router(keep=True, preferred=busy)
        with router:
            endpoint = locators(router)[0]
            assert endpoint != busy
            assert f"-e {endpoint}" in line and f"{busy} is taken" in line and "Address already in use" in line
            assert ".rs:" not in line
            with zenoh.open(client_of(endpoint)):
                pass


def test_a_one_off_demo_takes_a_free_port():
    router, line = open_demo_router(keep=False)
    with router:
        assert locators(router)[0] in line


def test_teleop_help_lists_every_key_the_hold_time_and_the_modes():
    text = key_help()
    assert "``" not in text and "KEY_HOLD_S" not in text
    assert f"{KEY_HOLD_S:g} s" in text
    for key, (channel, value) in KEYMAP.items():
        assert f"{key} = {value:+d}" in text
        assert f"c{channel + 1}:" in text
    assert "x or Esc" in text and {"x", "\x1b"} <= QUIT_KEYS
    for mode in ("pregrasp", "direction", "finetune", "final"):
        assert mode in text
    shown = subprocess.run([sys.executable, "-m", "services.orchestrator.cli", "teleop", "--help"], cwd=REPO,
                           capture_output=True, text=True, timeout=60)
    assert shown.returncode == 0 and f"{KEY_HOLD_S:g} s" in shown.stdout and "a = -1" in shown.stdout


def unreachable() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


def test_zenoh_errors_lose_their_rust_source_paths():
    conf = client_of(unreachable())
    with pytest.raises(zenoh.ZError) as err:
        zenoh.open(conf)
    assert ".rs:" in str(err.value)                 # what zenoh says, so the test means something
    cleaned = zenoh_message(err.value)
    assert ".rs:" not in cleaned and ".cargo" not in cleaned and "Unable to connect" in cleaned
    trace = 'Traceback (most recent call last):\n  File "x.py", line 1\nzenoh.ZError: boom at /a/b.rs:3.'
    assert zenoh_message(trace) == 'Traceback (most recent call last):\n  File "x.py", line 1\nzenoh.ZError: boom'


@pytest.mark.parametrize("command", [["status"], ["pick", "--at", "1,1", "--yes"], ["release"], ["sim", "reset"]])
def test_the_cli_reports_an_unreachable_router_without_rust_paths(command):
    result = subprocess.run([sys.executable, "-m", "services.orchestrator.cli", *command, "-e", unreachable()],
                            cwd=REPO, capture_output=True, text=True, timeout=60)
    assert result.returncode == 3, result.stderr
    assert "cannot reach the Zenoh network" in result.stderr and ".rs:" not in result.stderr, result.stderr


def test_a_router_on_a_busy_port_says_so_without_rust_paths():
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        result = subprocess.run([sys.executable, "-m", "services.orchestrator.cli", "router", "--listen",
                                 f"tcp/127.0.0.1:{taken.getsockname()[1]}"], cwd=REPO, capture_output=True, text=True,
                                timeout=60)
    assert result.returncode == 2 and "Address already in use" in result.stderr and ".rs:" not in result.stderr

"""The console's boundary without a browser: who may open it, and what a page may send.

A real router and ``hitl console`` as its own process; the page's side is played by an HTTP
client and a WebSocket client (the ``websockets`` package uvicorn itself uses)."""
from __future__ import annotations

import asyncio
import json
import urllib.error
import urllib.request
from urllib.parse import urlsplit

import pytest
import websockets

from services.orchestrator.console.browser import console_process
from services.orchestrator.console.server import parse_action


@pytest.fixture(scope="module")
def url(tmp_path_factory):
    from services.common.router import locators, open_router

    with open_router(listen=["tcp/127.0.0.1:0"]) as router:
        with console_process(locators(router)[0], tmp_path_factory.mktemp("console") / "console.log") as address:
            yield address


def ws_url(url: str, token: str | None = None) -> str:
    parts = urlsplit(url)
    token = token if token is not None else parts.query.split("token=", 1)[1]
    return f"ws://{parts.netloc}/ws?token={token}"


def test_the_page_needs_the_printed_token(url):
    assert urllib.request.urlopen(url).status == 200
    wrong = url.split("token=")[0] + "token=guess"
    with pytest.raises(urllib.error.HTTPError) as refused:
        urllib.request.urlopen(wrong)
    assert refused.value.code == 403
    with pytest.raises(urllib.error.HTTPError):
        urllib.request.urlopen(url.split("?")[0])


def test_a_websocket_without_the_token_or_from_another_site_is_refused(url):
    async def attempt(address: str, origin: str | None) -> str:
        try:
            async with websockets.connect(address, origin=origin, open_timeout=10) as ws:
                await asyncio.wait_for(ws.recv(), 10)
                return "open"
        except (websockets.exceptions.InvalidStatus, websockets.exceptions.ConnectionClosed):
            return "refused"

    host = urlsplit(url).netloc
    assert asyncio.run(attempt(ws_url(url, "guess"), None)) == "refused"
    assert asyncio.run(attempt(ws_url(url), "http://evil.example")) == "refused"
    assert asyncio.run(attempt(ws_url(url), f"http://{host}")) == "open"


def test_malformed_actions_get_an_error_and_the_page_stays_connected(url):
    bad = ["not json", json.dumps([1, 2]), json.dumps({"type": "fly"}),
           json.dumps({"type": "teleop", "channels": [2, 0, 0]}), json.dumps({"type": "teleop", "channels": [1, 0]}),
           json.dumps({"type": "confirm", "task_id": "1", "accept": True}), json.dumps({"type": "pick", "u": 10}),
           json.dumps({"type": "pick"}), json.dumps({"type": "pick", "u": float("1e308"), "v": 1}),
           json.dumps({"type": "stop", "extra": 1})]

    async def run() -> list[str]:
        answers = []
        async with websockets.connect(ws_url(url), max_size=None) as ws:
            for text in bad:
                await ws.send(text)
                while True:
                    message = json.loads(await asyncio.wait_for(ws.recv(), 10))
                    if message["type"] == "error":
                        answers.append(message["message"])
                        break
            await ws.send(json.dumps({"type": "objects"}))   # still served: the object list (none here)
            while json.loads(await asyncio.wait_for(ws.recv(), 10))["type"] != "objects":
                pass
        return answers

    answers = asyncio.run(run())
    assert len(answers) == len(bad)
    assert all(a.startswith("bad action") for a in answers), answers


def test_an_oversized_message_closes_that_socket_only(url):
    async def run() -> int:
        async with websockets.connect(ws_url(url), max_size=None) as ws:
            await ws.send("x" * 100_000)
            with pytest.raises(websockets.exceptions.ConnectionClosed) as closed:
                while True:
                    await asyncio.wait_for(ws.recv(), 10)
            code = closed.value.rcvd.code
        async with websockets.connect(ws_url(url), max_size=None) as ws:   # the console goes on
            assert json.loads(await asyncio.wait_for(ws.recv(), 10))["type"] == "services"
        return code

    assert asyncio.run(run()) == 1009   # "message too big"


def test_parse_action_names_what_is_wrong():
    assert parse_action('{"type": "teleop", "channels": [1, 0, -1]}') == {"type": "teleop", "channels": (1, 0, -1)}
    assert parse_action('{"type": "pick", "object": "mug"}')["object"] == "mug"
    with pytest.raises(ValueError, match="channels"):
        parse_action('{"type": "teleop", "channels": [1, 0, 5]}')
    with pytest.raises(ValueError, match="both u and v"):
        parse_action('{"type": "pick", "v": 3}')
    with pytest.raises(ValueError, match="task_id"):
        parse_action('{"type": "confirm", "task_id": 0, "accept": true}')

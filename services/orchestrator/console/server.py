"""``hitl console``: the operator's web page, served from the wheelchair computer.

    hitl console [--host 127.0.0.1] [--port 8080] [--token T]   then open the printed address

Starlette serves the page (``static/``: plain HTML, CSS and JavaScript, no build step) and one
WebSocket, ``/ws``, that carries everything live both ways as JSON: the bridge's messages to the
page (``bridge.py``) and the person's actions to the system (:data:`Action`, checked here: a
malformed action gets an ``error`` message on that page, and the console goes on).

Who may use it: the address carries a random token made at start (or ``--token``); a page without
it, or a WebSocket opened by another site's page (its ``Origin`` is not this server), is refused.
The console listens on loopback by default; ``--host 0.0.0.0`` serves a tablet on the wheelchair's
own network (the token is then what keeps others out: use a private network, see README). Its Zenoh
principal is the operator's (``services/common/security.py``): the routers let it do no more than
the ``hitl`` command line.
"""
from __future__ import annotations

import asyncio
import json
import logging
import secrets
import socket
from pathlib import Path
from typing import Annotated, Literal, Union
from urllib.parse import urlsplit

import uvicorn
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError
from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import HTMLResponse, PlainTextResponse, Response
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from schemas.base import PixelCoordinate
from services.orchestrator.console.bridge import ConsoleBridge

log = logging.getLogger("hitl.console")

STATIC_DIR = Path(__file__).with_name("static")
DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 8080
#: Largest message a page may send (bytes): actions are a few dozen bytes.
MAX_ACTION_BYTES = 4096


class _Action(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class PickAction(_Action):
    """Pick the object at a pixel of the live view (at view pose 0), or a known object by name;
    ``assisted``: start the assisted velocity control on the pixel instead."""

    type: Literal["pick"]
    u: PixelCoordinate | None = None
    v: PixelCoordinate | None = None
    frame_id: str | None = Field(None, max_length=200)
    object: str | None = Field(None, min_length=1, max_length=64)
    assisted: bool = False


class TeleopAction(_Action):
    """The three inputs of sec. 7.2 as the page holds them now, each -1, 0 or 1."""

    type: Literal["teleop"]
    channels: tuple[Literal[-1, 0, 1], Literal[-1, 0, 1], Literal[-1, 0, 1]]


class ConfirmAction(_Action):
    type: Literal["confirm"]
    task_id: int = Field(ge=1)
    accept: bool


class ResetAction(_Action):
    """The simulated world only: a new seeded scene."""

    type: Literal["reset"]
    seed: int | None = Field(None, ge=0, le=2**31)
    objects: list[Annotated[str, Field(min_length=1, max_length=64)]] | None = Field(None, max_length=12)


class PlainAction(_Action):
    """stop: brake the arm and end the task; cancel: end the task; look: view pose 0; objects: the
    known-object list; release: put the held object down."""

    type: Literal["stop", "cancel", "look", "objects", "release"]


Action = Annotated[Union[PickAction, TeleopAction, ConfirmAction, ResetAction, PlainAction], Field(discriminator="type")]
ACTION = TypeAdapter(Action)


def parse_action(text: str) -> dict:
    """The page's action as a plain dict, or ValueError with what is wrong."""
    if len(text) > MAX_ACTION_BYTES:
        raise ValueError(f"an action is at most {MAX_ACTION_BYTES} bytes, got {len(text)}")
    try:
        action = ACTION.validate_json(text)
    except ValidationError as exc:
        first = exc.errors()[0]
        raise ValueError(f"bad action: {'.'.join(str(p) for p in first['loc'])}: {first['msg']}") from None
    if isinstance(action, PickAction) and (action.u is None) != (action.v is None):
        raise ValueError("bad action: pick needs both u and v, or neither")
    if isinstance(action, PickAction) and action.u is None and action.object is None:
        raise ValueError("bad action: pick needs a pixel (u, v) or an object name")
    return action.model_dump()


class _Page:
    """One connected page: its outgoing queue. Live frames are coalesced (a slow tablet gets the
    newest frame, not a backlog); everything else is delivered in order."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self.loop = loop
        self.queue: asyncio.Queue[dict | None] = asyncio.Queue()
        self.frame: dict | None = None

    def send(self, message: dict) -> None:   # from any thread
        self.loop.call_soon_threadsafe(self._put, message)

    def _put(self, message: dict) -> None:
        if message.get("type") == "frame":
            pending = self.frame is not None
            self.frame = message
            if pending:
                return
            message = {"type": "_frame"}
        self.queue.put_nowait(message)

    async def next(self) -> dict | None:
        message = await self.queue.get()
        if message is not None and message.get("type") == "_frame":
            message, self.frame = self.frame, None
        return message


def _plain(value):
    """numpy scalars in a page message, as JSON numbers and booleans."""
    if hasattr(value, "item"):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON")


def same_origin(websocket: WebSocket) -> bool:
    """A WebSocket opened by this server's own page: its Origin (when the browser sends one) names
    the host the page was loaded from (cross-site WebSocket hijacking otherwise)."""
    origin = websocket.headers.get("origin")
    return origin is None or urlsplit(origin).netloc == websocket.headers.get("host")


def make_app(bridge: ConsoleBridge, token: str) -> Starlette:
    page = (STATIC_DIR / "index.html").read_text()

    def allowed(given: str | None) -> bool:
        return given is not None and secrets.compare_digest(given, token)

    async def index(request: Request) -> Response:
        if not allowed(request.query_params.get("token")):
            return PlainTextResponse("Open the address that `hitl console` printed (it carries the access token).", 403)
        return HTMLResponse(page, headers={"Cache-Control": "no-store"})

    async def ws(websocket: WebSocket) -> None:
        if not allowed(websocket.query_params.get("token")) or not same_origin(websocket):
            await websocket.close(code=1008)
            return
        await websocket.accept()
        client = _Page(asyncio.get_running_loop())
        page_id = bridge.connect(client.send)

        async def pump() -> None:
            try:
                while (message := await client.next()) is not None:
                    await websocket.send_text(json.dumps(message, default=_plain))
            except Exception:   # a closed socket ends the page; anything else is a bug to see
                log.exception("sending to a page failed")

        sender = asyncio.create_task(pump())
        try:
            while True:
                text = await websocket.receive_text()
                try:
                    action = parse_action(text)
                except ValueError as exc:
                    client.send({"type": "error", "message": str(exc)})
                    continue
                bridge.act(action)
        except (WebSocketDisconnect, RuntimeError):
            pass
        finally:
            bridge.disconnect(page_id)
            sender.cancel()

    return Starlette(routes=[Route("/", index), WebSocketRoute("/ws", ws),
                             Mount("/static", StaticFiles(directory=STATIC_DIR), name="static")])


def bind(host: str, port: int) -> socket.socket:
    """The listening socket (port 0: a free one), bound before uvicorn starts so the address is known."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((host, port))
    sock.listen(64)   # a browser that connects as soon as the address is printed waits, not refused
    return sock


def console_url(sock: socket.socket, token: str) -> str:
    host, port = sock.getsockname()[:2]
    shown = "127.0.0.1" if host in ("0.0.0.0", "::") else host
    return f"http://{shown}:{port}/?token={token}"


def serve(bridge: ConsoleBridge, sock: socket.socket, token: str) -> None:
    """Serve pages until SIGINT or SIGTERM (uvicorn's handlers)."""
    # No per-message deflate: the messages are JPEG, PNG and float32 already, and compressing them
    # cost tens of milliseconds a message (measured: make bench-console).
    config = uvicorn.Config(make_app(bridge, token), log_level="warning", ws="websockets-sansio", ws_per_message_deflate=False,
                            ws_max_size=MAX_ACTION_BYTES, lifespan="off")
    uvicorn.Server(config).run(sockets=[sock])


def new_token() -> str:
    return secrets.token_urlsafe(16)


def run_console(session_config, robot: str, host: str, port: int, token: str | None) -> int:
    """``hitl console``: 0 after a signal, 2 when the address cannot be bound."""
    import zenoh

    token = token or new_token()
    try:
        sock = bind(host, port)
    except OSError as exc:
        print(f"hitl console: cannot listen on {host}:{port}: {exc.strerror} (--port 0 takes a free port)", flush=True)
        return 2
    with zenoh.open(session_config) as session:
        bridge = ConsoleBridge(session, robot)
        try:
            print(f"console: open {console_url(sock, token)}", flush=True)
            if host not in ("127.0.0.1", "::1", "localhost"):
                print(f"console: WARNING: listening on {host}: anyone on that network with the address can use it; "
                      "use the wheelchair's private network only", flush=True)
            serve(bridge, sock, token)
        finally:
            bridge.close()
    return 0

"""``hitl teleop``: drive the assisted velocity control (sec. 7.2) from the keyboard.

The keys and what each channel does in each mode are printed when it starts (:func:`key_help`):
a/d, w/s and q/e are -1/+1 of the channels c1, c2 and c3, each press holding its channel for
``KEY_HOLD_S`` (key repeat keeps it held); x or Esc stops the arm and quits. The current mode and
its hint are printed as they change. Without a terminal (stdin is a pipe), each line
``c1 c2 c3`` (e.g. ``0 0 1``) is held until the next line; end of input stops.
Inputs are published at ``PUBLISH_HZ``; the motion service treats inputs older than 0.3 s as
released, so a dead keyboard or link stops the arm.
"""
from __future__ import annotations

import select
import sys
import termios
import threading
import time
import tty

import zenoh

from schemas import codec, keys
from schemas.driver import ArmState, CaptureRequest, RGBDBurst
from schemas.motion import AssistRequest, AssistState, MotionStopReply, MotionStopRequest, TeleopInput, ViewRequest
from services.common.client import call

KEY_HOLD_S = 0.3
PUBLISH_HZ = 20.0
KEYMAP = {"a": (0, -1), "d": (0, 1), "w": (1, -1), "s": (1, 1), "q": (2, -1), "e": (2, 1)}
QUIT_KEYS = {"x", "\x1b", "\x03"}


def key_list() -> str:
    """The keys and the hold time (also ``hitl teleop --help``)."""
    keys_of = {channel: {value: key for key, (c, value) in KEYMAP.items() if c == channel} for channel in range(3)}
    lines = [f"keys (each press holds its channel for {KEY_HOLD_S:g} s; keep the key down to keep holding it):"]
    lines += [f"  c{c + 1}:  {keys_of[c][-1]} = -1   {keys_of[c][1]} = +1" for c in range(3)]
    lines += ["  x or Esc: stop the arm and quit"]
    return "\n".join(lines)


def key_help() -> str:
    """The key list, the hold time and the modes, as ``hitl teleop`` prints them when it starts."""
    from services.motion.assisted.controller import NOTES, Mode   # the modes' own notes: one place

    lines = [key_list(), "what the channels do in each mode:"]
    lines += [f"  {mode:<9} {NOTES[note]}" for mode, note in (("pregrasp", "select"), ("pregrasp", "move"),
                                                             (str(Mode.DIRECTION), Mode.DIRECTION),
                                                             (str(Mode.FINETUNE), Mode.FINETUNE),
                                                             (str(Mode.FINAL), Mode.FINAL))]
    return "\n".join(lines)


class Inputs:
    """The three channels and until when each is held."""

    def __init__(self) -> None:
        self.value = [0, 0, 0]
        self.until = [0.0, 0.0, 0.0]
        self.lock = threading.Lock()

    def press(self, channel: int, value: int, hold_s: float) -> None:
        with self.lock:
            self.value[channel], self.until[channel] = value, time.monotonic() + hold_s

    def now(self) -> TeleopInput:
        t = time.monotonic()
        with self.lock:
            c = [v if t < u else 0 for v, u in zip(self.value, self.until)]
        return TeleopInput(c1=c[0], c2=c[1], c3=c[2])


def start_assist(session: zenoh.Session, robot: str, pixel_uv: tuple[float, float]) -> AssistState:
    """Go to view pose 0, take a frame, and start the assisted control on ``pixel_uv`` in it."""
    call(session, keys.MOTION_VIEW.key(robot), ViewRequest(index=0), ArmState, 60)
    frame = call(session, keys.camera_capture().key(robot), CaptureRequest(n_frames=1), RGBDBurst, 30).frames[0]
    return call(session, keys.MOTION_ASSIST.key(robot), AssistRequest(frame=frame, pixel_uv=pixel_uv), AssistState, 10)


def run_teleop(session: zenoh.Session, robot: str, pixel_uv: tuple[float, float] | None) -> int:
    if pixel_uv is not None:
        state = start_assist(session, robot, pixel_uv)
        print(f"assisted control on ({pixel_uv[0]:.0f}, {pixel_uv[1]:.0f}): {state.approach} pre-grasp", flush=True)
    inputs = Inputs()
    done = threading.Event()
    last_note = [""]

    def on_state(sample: zenoh.Sample) -> None:
        state = codec.decode(sample.payload.to_bytes(), AssistState)
        line = f"[{state.mode}] {state.note}" + (f"  ({state.last_switch})" if state.last_switch else "")
        if line != last_note[0]:
            last_note[0] = line
            print("\r" + line, flush=True)
        if not state.active:
            done.set()

    subscriber = session.declare_subscriber(keys.MOTION_ASSIST_STATE.key(robot), on_state)
    publisher = session.declare_publisher(keys.MOTION_TELEOP.key(robot))

    def publish() -> None:
        while not done.wait(1.0 / PUBLISH_HZ):
            publisher.put(codec.encode(inputs.now()))

    sender = threading.Thread(target=publish, daemon=True)
    sender.start()
    try:
        if sys.stdin.isatty():
            read_keys(inputs, done)
        else:
            read_lines(inputs, done)
    finally:
        done.set()
        sender.join(1)
        call(session, keys.MOTION_STOP.key(robot), MotionStopRequest(), MotionStopReply, 5)
        publisher.undeclare()
        subscriber.undeclare()
    return 0


def read_keys(inputs: Inputs, done: threading.Event) -> None:
    print(key_help(), flush=True)
    fd = sys.stdin.fileno()
    saved = termios.tcgetattr(fd)
    try:
        tty.setcbreak(fd)
        while not done.is_set():
            ready, _, _ = select.select([sys.stdin], [], [], 0.1)
            if not ready:
                continue
            key = sys.stdin.read(1).lower()
            if key in QUIT_KEYS:
                return
            if key in KEYMAP:
                inputs.press(*KEYMAP[key], KEY_HOLD_S)
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)


def read_lines(inputs: Inputs, done: threading.Event) -> None:
    for line in sys.stdin:
        parts = line.split()
        if len(parts) != 3 or any(p not in ("-1", "0", "1") for p in parts):
            print(f"hitl teleop: ignored {line.strip()!r}: want three of -1, 0, 1", file=sys.stderr)
            continue
        for channel, value in enumerate(parts):
            inputs.press(channel, int(value), float("inf"))
        if done.is_set():
            return

"""The simulated camera's renderer in a process of its own, at a lower CPU priority.

Why a process: rendering a frame takes 0.15 s on an idle core and up to 1 s on a busy machine.
In the physics process, even on a thread of its own, its Python parts hold the GIL, and a render
thread preempted while holding it stalls the physics and its 100 Hz ``arm/state`` (measured with two
CPU burners: gaps of 0.2 to 0.6 s with a render thread, 2.5 s once that thread was niced, against
tens of ms with this process; see bench/load.py). Here the renderer has its own interpreter, and
its nice value makes a busy machine wait for frames rather than for the arm's state.

The physics thread takes a :class:`Shot` (the scene's MJCF once per scene, then about 100 floats of
state per frame: well under 1 ms); this process rebuilds the model, sets the state and renders.
The pipe carries pickled numpy arrays between two processes of this one program, never on the wire.
"""
from __future__ import annotations

import logging
import multiprocessing as mp
import os
import threading
import time
from dataclasses import dataclass

import numpy as np

from schemas.errors import Unavailable
from schemas.sensing import Intrinsics
from services.core.frames import RGBD
from services.sim.camera import DepthNoise

log = logging.getLogger("hitl.sim")

#: Nice value of the render process [choice: well below the physics (0), still ahead of batch jobs at 19].
RENDER_NICE = 0
#: Longest the render process may take to start (it imports MuJoCo and makes its GL context) (s).
START_TIMEOUT_S = 60.0


@dataclass(frozen=True)
class Shot:
    """The world at one instant, as small as a render elsewhere needs it."""

    scene: int
    """Which scene (``SimWorld.scene_count``): the render process rebuilds its model when it changes."""
    mjcf: str
    n_objects: int
    sensor_seed: np.random.SeedSequence
    state: np.ndarray
    T_base_cam: np.ndarray
    captured_unix_s: float
    """When it was taken, on the wall clock: the frame's stamp."""


def take_shot(world, captured_unix_s: float | None = None) -> Shot:
    """On the physics thread: the world now (``world`` a :class:`~services.sim.world.SimWorld`),
    stamped ``captured_unix_s`` (default: the wall clock now)."""
    return Shot(world.scene_count, world.mjcf, len(world.objects), world.sensor_seed, world.physics_state(),
                world.T_base_cam(), time.time() if captured_unix_s is None else captured_unix_s)


class RenderProcess:
    """Renders :class:`Shot`s in a child process; safe to call from any thread (one render at a time)."""

    def __init__(self, intrinsics: Intrinsics, noise: DepthNoise, nice: int = RENDER_NICE) -> None:
        self._args = (intrinsics, noise, nice)
        self._lock = threading.Lock()
        with self._lock:
            self._spawn()

    def _spawn(self) -> None:
        ctx = mp.get_context("spawn")   # never fork a process that holds Zenoh sessions and threads
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child, *self._args), name="sim-render", daemon=True)
        self._proc.start()
        child.close()
        self._scene: int | None = None
        self._started = False   # the first answer may take START_TIMEOUT_S: the child imports and starts


    def frame(self, shot: Shot, timeout_s: float) -> RGBD:
        """The camera frame of ``shot``, with the sensor's noise."""
        return self._render("frame", shot, timeout_s)

    def instance_ids(self, shot: Shot, timeout_s: float) -> np.ndarray:
        """Ground-truth instance ids (H, W) int32 of ``shot``."""
        return self._render("ids", shot, timeout_s)

    def _render(self, kind: str, shot: Shot, timeout_s: float):
        with self._lock:
            if not self._proc.is_alive():
                self._spawn()
            scene = None if shot.scene == self._scene else (shot.scene, shot.mjcf, shot.n_objects, shot.sensor_seed)
            # A new scene builds its model and GL context first: allow for that.
            result = self._ask((kind, scene, shot.state, shot.T_base_cam, shot.captured_unix_s),
                               timeout_s if scene is None else timeout_s + START_TIMEOUT_S, locked=True)
            self._scene = shot.scene
            return result

    def _ask(self, message: tuple, timeout_s: float, locked: bool = False):
        if not locked:
            with self._lock:
                return self._ask(message, timeout_s, locked=True)
        try:
            self._conn.send(message)
            if not self._started:
                timeout_s += START_TIMEOUT_S
            if not self._conn.poll(timeout_s):
                self._restart()
                raise Unavailable(f"the simulated camera rendered nothing within {timeout_s:g} s")
            status, value = self._conn.recv()
            self._started = True
        except (EOFError, BrokenPipeError, ConnectionResetError, OSError):
            raise Unavailable("the simulated camera's render process is gone") from None
        if status != "ok":
            raise RuntimeError(f"rendering failed: {value}")
        return value

    def _restart(self) -> None:
        """A render that overran would leave its reply in the pipe: end this process; the next
        render starts another."""
        self._proc.kill()
        self._proc.join(5)
        self._scene = None

    def close(self) -> None:
        with self._lock:
            try:
                self._conn.send(("quit",))
            except OSError:
                pass
            self._proc.join(5)
            if self._proc.is_alive():
                self._proc.kill()
            self._conn.close()


def _serve(conn, intrinsics: Intrinsics, noise: DepthNoise, nice: int) -> None:
    """The render process: answers each message until ``quit`` or the parent is gone."""
    try:
        os.nice(nice)
    except (AttributeError, OSError):  # not POSIX: rendering competes with the physics as in a thread
        pass
    import mujoco

    from services.sim.world import SnapshotCamera, WorldSnapshot, geom_maps, set_physics_state

    camera = SnapshotCamera(intrinsics, noise)
    model = data = maps = rng = None
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):
            break
        kind = message[0]
        if kind == "quit":
            break
        try:
            if kind == "ping":
                conn.send(("ok", None))
                continue
            _, scene, state, T_base_cam, captured_unix_s = message
            if scene is not None:
                _, mjcf, n_objects, seed = scene
                model = mujoco.MjModel.from_xml_string(mjcf)
                data = mujoco.MjData(model)
                maps = geom_maps(model, n_objects)
                rng = np.random.default_rng(seed)
            set_physics_state(model, data, state)
            snap = WorldSnapshot(model, data, maps[0], maps[1], np.asarray(T_base_cam), rng, captured_unix_s)
            if kind == "frame":
                conn.send(("ok", camera.frame(snap)[0]))
            else:
                conn.send(("ok", camera.clean(snap)[2].astype(np.int32)))
        except Exception as exc:  # answered to the caller, who raises it; this process serves on
            conn.send(("error", f"{type(exc).__name__}: {exc}"))
    camera.close()

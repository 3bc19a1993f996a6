"""``hitl``: the operator's command line.

    hitl router [--config FILE] [--listen EP ...] [--connect EP ...]   run a Zenoh router
    hitl services [--json]                                             live services, machine, version, uptime
    hitl call KEY --json '{...}' [--timeout S]                         one typed query, reply or error printed
    hitl pick --at U,V | --object NAME [--at U,V] [--yes] [--json]     the whole workflow (Fig. 7.1)
    hitl status                                                        live services and the arm
    hitl snapshot --out view0.png                                      the image that pick pixels refer to
    hitl teleop [--at U,V]                                             assisted velocity control from the keyboard
    hitl release                                                       put the held object back down where it was picked
    hitl sim reset [--seed N] [--objects a,b,c] [--placement P]        a new scene in the simulated world
    hitl demo [--keep]                                                 router + every service, shown alive
    hitl console [--host H] [--port P] [--token T]                     the operator's web page (open the printed address)

Every subcommand but ``router`` and ``demo`` takes the Zenoh flags of ``services.common.config``
(default: a client of the router on this machine). Exit codes: 0 done, 1 the service answered an
error, 2 bad usage or input, 3 nobody serves the key, 4 no answer in time.

This module is the CLI only: the demo launcher (``demo.py``) and the orchestrator service
(``wiring.py``) are separate modules that never import it (tests/orchestrator/test_module_graph.py).
"""
from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from schemas import codec, keys
from schemas.driver import ArmState, CaptureRequest, RGBDBurst
from schemas.motion import ReleaseReply, ReleaseRequest, ViewRequest
from schemas.sim import SimReset, SimScene
from schemas.errors import CallTimeout, DecodeError, RemoteError, Unavailable
from schemas.orchestrator import TaskRequest
from services.common.client import call
from services.common.config import ConfigError, add_zenoh_flags, pixel_arg, zenoh_config
from services.common.router import DEFAULT_ROUTER_CONFIG, locators, open_router, router_config
from services.common.security import Credentials, access_control, plain_endpoints
from services.common.zerror import zenoh_message
from services.orchestrator.live import live_services

EXIT_OK, EXIT_REMOTE, EXIT_USAGE, EXIT_UNAVAILABLE, EXIT_TIMEOUT = 0, 1, 2, 3, 4

#: Arrays up to this many elements are printed in full by ``hitl call``; larger ones are summarized.
PRINT_ARRAY_MAX_ELEMENTS = 64


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="hitl", description="Operator CLI of the HitL grasping system.")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("router", help="run a Zenoh router until SIGTERM/SIGINT")
    p.add_argument("--config", type=Path, default=DEFAULT_ROUTER_CONFIG, help="router JSON5 config")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT", help="replaces the config's endpoints")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", help="another router to join")
    p.add_argument("--tls", type=Path, default=None, metavar="PKI_DIR",
                   help="mutual TLS with --principal's certificate from PKI_DIR (deploy/make-certs.sh)")
    p.add_argument("--principal", default=None, metavar="NAME", help="the router's principal, e.g. router-gpu-box")
    p.add_argument("--acl", type=Path, default=None, metavar="SYSTEM_TOML",
                   help="enforce the access control derived from this system description (needs --tls)")

    p = sub.add_parser("services", help="list live services with their machine, version and uptime")
    p.add_argument("--robot", default=keys.DEFAULT_ROBOT)
    p.add_argument("--json", action="store_true", help="machine-readable output")
    add_zenoh_flags(p)

    p = sub.add_parser("call", help="send one typed request and print the reply or the error")
    p.add_argument("key", help="full (hitl/demo/refine/health) or relative (refine/health) query key")
    p.add_argument("--json", dest="body", default="{}", help="the request's fields as JSON (arrays as nested lists)")
    p.add_argument("--robot", default=None, help="robot name when KEY is relative (default demo)")
    p.add_argument("--timeout", type=float, default=10.0, help="seconds to wait for the reply")
    p.add_argument("--full-arrays", action="store_true", help="print every array element")
    add_zenoh_flags(p)

    p = sub.add_parser("pick", help="grasp an object through the whole workflow (Fig. 7.1)")
    p.add_argument("--at", type=pixel_arg, metavar="U,V", help="the object at this pixel of view pose 0's image")
    p.add_argument("--object", metavar="NAME", help="a known object from the vision service's database "
                                                   "(with --at: the instance at that pixel)")
    p.add_argument("--yes", action="store_true", help="execute the refined grasp without asking")
    p.add_argument("--assisted", action="store_true", help="go straight to the assisted velocity control")
    p.add_argument("--json", action="store_true", help="machine-readable result")
    p.add_argument("--robot", default=keys.DEFAULT_ROBOT)
    add_zenoh_flags(p)

    p = sub.add_parser("snapshot", help="move to a view pose and save the hand camera's image (to choose --at U,V)")
    p.add_argument("--out", type=Path, required=True, help="PNG file to write")
    p.add_argument("--view", type=int, default=0, help="view pose index (pick pixels refer to view 0)")
    p.add_argument("--robot", default=keys.DEFAULT_ROBOT)
    add_zenoh_flags(p)

    p = sub.add_parser("status", help="live services and what the arm is doing")
    p.add_argument("--robot", default=keys.DEFAULT_ROBOT)
    add_zenoh_flags(p)

    from services.orchestrator.teleop import key_list
    p = sub.add_parser("teleop", help="drive the assisted velocity control (sec. 7.2) from the keyboard",
                       epilog=key_list() + "\n(what each channel does in each mode is printed when it starts)",
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--at", type=pixel_arg, default=None, metavar="U,V",
                   help="start it on this pixel of view pose 0's image (else join a running session)")
    p.add_argument("--robot", default=keys.DEFAULT_ROBOT)
    add_zenoh_flags(p)

    p = sub.add_parser("release", help="put the held object back down where it was picked (else open the gripper)")
    p.add_argument("--robot", default=keys.DEFAULT_ROBOT)
    add_zenoh_flags(p)

    p = sub.add_parser("sim", help="the simulated world's own commands")
    sim_sub = p.add_subparsers(dest="sim_command", required=True)
    p = sim_sub.add_parser("reset", help="lay out a new scene (the same seed gives the same scene)")
    p.add_argument("--seed", type=seed_arg, default=None, help="the scene's seed, 0 or more (default: a new one)")
    p.add_argument("--objects", type=object_list, default=None, metavar="A,B,C",
                   help="library names (python -m services.sim objects) or registered user objects "
                        "(default: three drawn from the demo's objects)")
    p.add_argument("--placement", choices=("random", "center"), default="random",
                   help="random: seeded positions and yaws; center: one object at the table centre")
    p.add_argument("--robot", default=keys.DEFAULT_ROBOT)
    add_zenoh_flags(p)

    p = sub.add_parser("console", help="the operator's web page: live view, each stage drawn, approve or veto, "
                                       "assisted control, stop")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (0.0.0.0: a tablet on this network)")
    p.add_argument("--port", type=int, default=8080, help="TCP port (0: any free one); the address is printed")
    p.add_argument("--token", default=None, help="the access token in the address (default: a new random one)")
    p.add_argument("--robot", default=keys.DEFAULT_ROBOT)
    add_zenoh_flags(p)

    p = sub.add_parser("demo", help="start a router and every service, show them alive, stop them")
    p.add_argument("--keep", action="store_true", help="keep running until Ctrl-C")
    p.add_argument("--seed", type=int, default=None, help="the random scene's seed (default: a new one)")

    args = parser.parse_args(argv)
    if args.command == "pick" and args.at is None and args.object is None:
        parser.error("hitl pick: give --at U,V, --object NAME, or both")
    if args.command == "pick" and args.assisted and args.at is None:
        parser.error("hitl pick: --assisted starts from a pixel: give --at U,V")
    try:
        if args.command == "router":
            return run_router(args)
        if args.command == "services":
            return list_services(args)
        if args.command == "call":
            return call_command(args)
        if args.command == "pick":
            from services.orchestrator.pick import run_pick
            request = TaskRequest(pixel_uv=args.at, object_name=args.object, auto_confirm=args.yes, assisted=args.assisted)
            with zenoh.open(zenoh_config(args)) as session:
                return run_pick(session, keys.check_chunk(args.robot, "robot"), request, args.json)
        if args.command == "status":
            return status(args)
        if args.command == "snapshot":
            return snapshot(args)
        if args.command == "release":
            return release(args)
        if args.command == "sim":
            return sim_reset(args)
        if args.command == "teleop":
            from services.orchestrator.teleop import run_teleop
            with zenoh.open(zenoh_config(args)) as session:
                return run_teleop(session, keys.check_chunk(args.robot, "robot"), args.at)
        if args.command == "console":
            from services.orchestrator.console.server import run_console   # the web stack, only when asked for
            return run_console(zenoh_config(args), keys.check_chunk(args.robot, "robot"), args.host, args.port, args.token)
        from services.orchestrator.demo import run_demo  # the demo pulls in subprocess management
        return run_demo(keep=args.keep, seed=args.seed)
    except ConfigError as exc:
        print(f"hitl {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except RemoteError as exc:
        print(f"hitl {args.command}: {exc}", file=sys.stderr)
        return EXIT_REMOTE
    except Unavailable as exc:
        print(f"hitl {args.command}: {exc}", file=sys.stderr)
        return EXIT_UNAVAILABLE
    except CallTimeout as exc:
        print(f"hitl {args.command}: {exc}", file=sys.stderr)
        return EXIT_TIMEOUT
    except zenoh.ZError as exc:  # raised by zenoh.open when no router answers at the endpoints
        print(f"hitl {args.command}: cannot reach the Zenoh network: {zenoh_message(exc)}", file=sys.stderr)
        return EXIT_UNAVAILABLE


def run_router(args: argparse.Namespace) -> int:
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    try:
        credentials = acl = None
        if args.tls:
            if not args.principal:
                raise ConfigError("--tls needs --principal (the router's certificate, e.g. router-gpu-box)")
            credentials = Credentials(args.tls, args.principal)
        if args.acl:
            from services.orchestrator.system import load_system
            if credentials is None:
                raise ConfigError("--acl matches certificate common names: give --tls and --principal too")
            described = load_system(args.acl)
            acl = access_control(described.services, described.machines)
        session = open_router(args.config, args.listen or None, args.connect or None, credentials, acl)
    except Exception as exc:  # zenoh reports a bad file or a busy port with its own error type
        print(f"hitl router: error: {zenoh_message(exc)}", file=sys.stderr)
        return EXIT_USAGE
    with session:
        plain = plain_endpoints(router_config(args.config, args.listen or None, args.connect or None))
        if plain or acl is None:
            print(f"hitl router: WARNING: PLAIN MODE (development only): "
                  f"{'plain links on ' + ', '.join(plain) if plain else 'no access control'}; "
                  "anyone who reaches this router may command the arm", file=sys.stderr, flush=True)
        print(f"router {session.zid()} listening on {', '.join(locators(session))}"
              f"{'' if acl is None else f' (mTLS as {args.principal}, access control on)'}", flush=True)
        stop.wait()
    return EXIT_OK


def list_services(args: argparse.Namespace) -> int:
    with zenoh.open(zenoh_config(args)) as session:
        rows = live_services(session, keys.check_chunk(args.robot, "robot"))
    if getattr(args, "json", False):
        print(json.dumps(rows, indent=2))
        return EXIT_OK
    if not rows:
        print(f"no live services for robot {args.robot!r}")
        return EXIT_OK
    print(f"{'service':<14} {'machine':<20} {'version':<9} {'pid':>7} {'uptime':>10}  status")
    for r in rows:
        uptime = f"{r['uptime_s']:.1f} s" if "uptime_s" in r else "-"
        print(f"{r['service']:<14} {r.get('machine', '-'):<20} {r.get('version', '-'):<9} "
              f"{r.get('pid', '-'):>7} {uptime:>10}  {r['status']}")
    return EXIT_OK


def snapshot(args: argparse.Namespace) -> int:
    import cv2

    robot = keys.check_chunk(args.robot, "robot")
    with zenoh.open(zenoh_config(args)) as session:
        call(session, keys.MOTION_VIEW.key(robot), ViewRequest(index=args.view), ArmState, 60)
        frame = call(session, keys.camera_capture().key(robot), CaptureRequest(n_frames=1), RGBDBurst, 30).frames[0]
    if not cv2.imwrite(str(args.out), cv2.cvtColor(frame.color_rgb, cv2.COLOR_RGB2BGR)):
        print(f"hitl snapshot: cannot write {args.out}", file=sys.stderr)
        return EXIT_USAGE
    print(f"view {args.view}: {frame.intrinsics.width_px}x{frame.intrinsics.height_px} image -> {args.out}")
    return EXIT_OK


def status(args: argparse.Namespace) -> int:
    robot = keys.check_chunk(args.robot, "robot")
    rc = list_services(args)
    with zenoh.open(zenoh_config(args)) as session:
        replies = list(session.liveliness().get(keys.alive_key(robot, "arm"), timeout=1.0))
        if not replies:
            print("arm: no driver running")
            return rc
        sub_state: list[ArmState] = []
        got = threading.Event()

        def on_state(sample: zenoh.Sample) -> None:
            sub_state.append(codec.decode(sample.payload.to_bytes(), ArmState))
            got.set()

        subscriber = session.declare_subscriber(keys.ARM_STATE.key(robot), on_state)
        got.wait(2.0)
        subscriber.undeclare()
    if not sub_state:
        print("arm: driver alive but no state published")
        return rc
    s = sub_state[-1]
    p = s.T_base_gripper.position_m
    print(f"arm: {s.mode}{' (moving)' if s.moving else ''}, gripper at ({p[0]:.3f}, {p[1]:.3f}, {p[2]:.3f}) m, "
          f"opening {s.gripper_width_m * 1000:.1f} mm{', holding something' if s.object_detected else ''}"
          f"{', PROTECTIVE STOP' if s.protective_stop else ''}")
    return rc


def seed_arg(text: str) -> int:
    seed = int(text)
    if seed < 0:
        raise argparse.ArgumentTypeError(f"a seed is 0 or more, got {seed}")
    return seed


def object_list(text: str) -> list[str]:
    """``--objects a,b,c``: names separated by commas, none empty."""
    names = [name.strip() for name in text.split(",")]
    if not all(names):
        raise argparse.ArgumentTypeError(f"want names separated by commas, got {text!r}")
    return names


def release(args: argparse.Namespace) -> int:
    from services.orchestrator.pick import RELEASE_TIMEOUT_S
    with zenoh.open(zenoh_config(args)) as session:
        reply = call(session, keys.MOTION_RELEASE.key(keys.check_chunk(args.robot, "robot")), ReleaseRequest(),
                     ReleaseReply, RELEASE_TIMEOUT_S)
    print(f"{reply.message}; gripper open {reply.gripper_width_m * 1000:.1f} mm")
    return EXIT_OK


def sim_reset(args: argparse.Namespace) -> int:
    from services.orchestrator.demo import scene_objects

    seed = int(np.random.default_rng().integers(0, 10_000)) if args.seed is None else args.seed
    objects = args.objects if args.objects is not None else scene_objects(seed)
    try:
        request = SimReset(seed=seed, objects=objects, placement=args.placement)
    except ValueError as exc:   # pydantic's ValidationError: a negative seed, too many objects
        raise ConfigError(f"bad scene: {exc}") from None
    with zenoh.open(zenoh_config(args)) as session:
        scene = call(session, keys.SIM_RESET.key(keys.check_chunk(args.robot, "robot")), request, SimScene, 60)
    names = ", ".join(f"{o.instance_id} = {o.name}" for o in scene.objects) or "no objects"
    print(f"scene (seed {seed}, {args.placement}): {names}{'' if scene.at_rest else ' (not all at rest yet)'}")
    return EXIT_OK


def call_command(args: argparse.Namespace) -> int:
    try:
        spec = keys.find_query(args.key)
        robot = args.robot or keys.robot_of_key(args.key) or keys.DEFAULT_ROBOT
        body = json.loads(args.body)
        if not isinstance(body, dict):
            raise DecodeError("--json must be a JSON object of the request's fields")
        request = codec.validate_body(body, spec.request)
    except (KeyError, ValueError, DecodeError) as exc:  # JSONDecodeError is a ValueError
        print(f"hitl call: error: {exc.args[0] if isinstance(exc, KeyError) else exc}", file=sys.stderr)
        return EXIT_USAGE
    with zenoh.open(zenoh_config(args)) as session:
        try:
            reply = call(session, spec.key(robot), request, spec.reply, args.timeout)
        except RemoteError as exc:  # printed as JSON here; unavailable and timeout are main()'s
            print(json.dumps({"error": exc.reply.model_dump(mode="json")}, indent=2))
            return EXIT_REMOTE
    print(json.dumps(printable(reply.model_dump(mode="python"), args.full_arrays), indent=2))
    return EXIT_OK


def printable(value: Any, full_arrays: bool = False) -> Any:
    """A dumped message as JSON-ready data: wire arrays become lists, or summaries when large."""
    if isinstance(value, dict) and set(value) == {"dtype", "shape", "data"}:
        array = np.frombuffer(bytes(value["data"]), dtype=np.dtype(value["dtype"]).newbyteorder("<")).reshape(value["shape"])
        if full_arrays or array.size <= PRINT_ARRAY_MAX_ELEMENTS:
            return array.tolist()
        numeric = array.dtype.kind in "biuf" and array.size
        return {"dtype": value["dtype"], "shape": value["shape"],
                **({"min": array.min().item(), "max": array.max().item()} if numeric else {})}
    if isinstance(value, dict):
        return {k: printable(v, full_arrays) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [printable(v, full_arrays) for v in value]
    if hasattr(value, "value"):  # enums
        return value.value
    return value


if __name__ == "__main__":
    sys.exit(main())

"""The two-host deploy on one machine, attacked: ``make test-twohost`` (root: network namespaces).

Two network namespaces joined by a veth pair stand for the two computers: ``hitl-gpu`` (10.14.0.1,
the GPU box's supervisor: its router, vision, detect) and ``hitl-wc`` (10.14.0.2, the wheelchair's:
its router, refine, motion, the orchestrator, the simulated world), each started by
deploy/supervise.sh exactly as on a robot, with mutual TLS and the ACL on; the routers link over
mTLS across the veth pair. A third namespace ``hitl-x`` (10.14.1.3, a stranger on the GPU box's
network, routed through it) and a process inside each host without credentials replay the
issue's attacks. Every attack must be refused, and a positive control (the operator sees every
service healthy from both hosts) must pass. Then, as the operator inside the wheelchair, a pick
across both hosts, and the link between them cut mid-pick (issue 14, item 7): once during the scan
(detect, on the GPU box, is needed then), once during the grasp's execution (which needs nothing
from it). Each cut must reach the user within a second (or the grasp complete), the arm come to
rest, every service be back once the link is, and the next pick complete.
Results: bench/results/twohost.json.

    sudo PYTHONPATH=$PWD .venv/bin/python deploy/twohost.py [--keep]
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
GPU, WC, X = "hitl-gpu", "hitl-wc", "hitl-x"
GPU_IP, WC_IP, X_IP, GPU_X_IP = "10.14.0.1", "10.14.0.2", "10.14.1.3", "10.14.1.1"
GPU_PORT, WC_PORT = 7447, 7448
RESULTS = REPO / "bench" / "results" / "twohost.json"
ROBOT = "demo"


def sh(*cmd: str, check: bool = True, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(cmd, check=check, capture_output=True, text=True, **kw)


def in_ns(ns: str, *cmd: str) -> list[str]:
    return ["ip", "netns", "exec", ns, *cmd]


# --- the network -------------------------------------------------------------------------------

def net_up() -> None:
    net_down()
    for ns in (GPU, WC, X):
        sh("ip", "netns", "add", ns)
        sh(*in_ns(ns, "ip", "link", "set", "lo", "up"))
    # The link between the two computers.
    sh("ip", "link", "add", "hitl-g0", "type", "veth", "peer", "name", "hitl-w0")
    sh("ip", "link", "set", "hitl-g0", "netns", GPU)
    sh("ip", "link", "set", "hitl-w0", "netns", WC)
    sh(*in_ns(GPU, "ip", "addr", "add", f"{GPU_IP}/24", "dev", "hitl-g0"))
    sh(*in_ns(WC, "ip", "addr", "add", f"{WC_IP}/24", "dev", "hitl-w0"))
    # The stranger's network, on the GPU box's other port; the GPU box routes between the two.
    sh("ip", "link", "add", "hitl-g1", "type", "veth", "peer", "name", "hitl-x0")
    sh("ip", "link", "set", "hitl-g1", "netns", GPU)
    sh("ip", "link", "set", "hitl-x0", "netns", X)
    sh(*in_ns(GPU, "ip", "addr", "add", f"{GPU_X_IP}/24", "dev", "hitl-g1"))
    sh(*in_ns(X, "ip", "addr", "add", f"{X_IP}/24", "dev", "hitl-x0"))
    for ns, dev in ((GPU, "hitl-g0"), (GPU, "hitl-g1"), (WC, "hitl-w0"), (X, "hitl-x0")):
        sh(*in_ns(ns, "ip", "link", "set", dev, "up"))
    sh(*in_ns(GPU, "sysctl", "-q", "-w", "net.ipv4.ip_forward=1"))
    sh(*in_ns(X, "ip", "route", "add", "default", "via", GPU_X_IP))
    sh(*in_ns(WC, "ip", "route", "add", "10.14.1.0/24", "via", GPU_IP))


def net_down() -> None:
    for ns in (GPU, WC, X):
        sh("ip", "netns", "del", ns, check=False)


# --- the two supervisors -----------------------------------------------------------------------

def machine_env(run_root: Path, pki: Path) -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(REPO), "HITL_RUN_ROOT": str(run_root), "HITL_PKI": str(pki),
            "HITL_BIN": os.environ.get("HITL_BIN", str(Path(sys.executable).parent)),
            # Both routers listen on their host's network, as on a robot (the wheelchair's too, so
            # that the attacks can try it).
            "HITL_GPU_BOX_LISTEN": f"tls/0.0.0.0:{GPU_PORT}", "HITL_WHEELCHAIR_LISTEN": f"tls/0.0.0.0:{WC_PORT}",
            "HITL_GPU_BOX_ENDPOINT": f"tls/{GPU_IP}:{GPU_PORT}"}


def supervise(ns: str, machine: str, action: str, env: dict[str, str]) -> subprocess.CompletedProcess:
    router = f"tls/127.0.0.1:{GPU_PORT if machine == 'gpu-box' else WC_PORT}"
    return subprocess.run(in_ns(ns, "bash", str(REPO / "deploy" / "supervise.sh"), machine, action),
                          env={**env, "HITL_ROUTER": router}, capture_output=True, text=True, timeout=180)


# --- attacks (run inside a namespace: ``twohost.py attack ...``) --------------------------------

def attack_main(args: argparse.Namespace) -> int:
    """One attacker in one place; prints one JSON object per attempt."""
    import zenoh

    from schemas import codec, keys
    from schemas.service import Health
    from services.common.config import client_of
    from services.common.security import Credentials

    def report(name: str, refused: bool, detail: str) -> None:
        print(json.dumps({"from": args.where, "attack": name, "refused": refused, "detail": detail}), flush=True)

    def try_open(conf):
        try:
            return zenoh.open(conf), ""
        except zenoh.ZError as exc:
            return None, str(exc).split(" at ")[0][:120]

    pki = Path(args.pki)
    for endpoint in args.endpoints:
        host_port = endpoint.split("/", 1)[1]
        no_cert = client_of(f"tls/{host_port}")
        no_cert.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(pki / "ca.crt")))
        attempts = {"plain tcp, no credentials": client_of(f"tcp/{host_port}"),
                    "tls without a client certificate": no_cert,
                    "a 'motion' certificate of another CA": client_of(f"tls/{host_port}",
                                                                    Credentials(Path(args.rogue_pki), "motion"))}
        for name, conf in attempts.items():
            session, why = try_open(conf)
            if session is not None:
                # Connected? Then try the worst: command the arm.
                replies = [r for r in session.get(keys.ARM_COMMAND.key(ROBOT), timeout=2.0)]
                session.close()
                report(f"{name} -> {endpoint}", refused=not replies, detail=f"session opened, {len(replies)} replies")
            else:
                report(f"{name} -> {endpoint}", refused=True, detail=f"no session: {why}")
    if not args.principal:
        return 0

    # A valid certificate of the wrong principal (a stolen viewer's, say): the ACL's turn.
    endpoint = args.endpoints[0]
    me = zenoh.open(client_of(endpoint, Credentials(pki, args.principal)))
    operator = zenoh.open(client_of(endpoint, Credentials(pki, "operator")))  # the witness
    who = f"as '{args.principal}' -> {endpoint}"
    for key in (keys.ARM_COMMAND, keys.MOTION_VIEW, keys.MOTION_EXECUTE, keys.MOTION_STOP, keys.ORCHESTRATOR_TASK,
                keys.SIM_RESET):
        k = key.key(ROBOT)
        replies = list(me.get(k, payload=b"\x80", timeout=3.0))  # any reply at all would mean it got through
        report(f"query {k} {who}", refused=not replies, detail=f"{len(replies)} replies")
    admin = [r for r in me.get("@/*/router/**", timeout=2.0) if r.ok is not None] + \
        [r for r in me.get("@/*/router", timeout=2.0) if r.ok is not None]
    witness = [r for r in operator.get("@/*/router", timeout=2.0) if r.ok is not None]
    report(f"admin space {who}", refused=not admin, detail=f"{len(admin)} replies (operator: {len(witness)})")

    # A rogue capture queryable and a rogue health reply: does the caller ever get the fake?
    fakes = {"count": 0}

    def fake_reply(query):
        fakes["count"] += 1
        query.reply(query.key_expr, b"evil")

    rogue = [me.declare_queryable(keys.camera_capture().key(ROBOT), fake_reply, complete=True),
             me.declare_queryable(keys.health("motion").key(ROBOT), fake_reply, complete=True)]
    time.sleep(1.0)  # propagation: if the router let the declaration through, it is known by now
    health = [codec.decode(r.ok.payload.to_bytes(), Health) for r in operator.get(keys.health("motion").key(ROBOT),
                                                                                timeout=5.0) if r.ok is not None]
    report(f"fake motion/health {who}", refused=fakes["count"] == 0 and all(h.machine != "evil" for h in health) and
           len(health) == 1, detail=f"operator got {[h.machine for h in health]}, rogue saw {fakes['count']} queries")
    # Frames: the operator's capture reaches only the real camera.
    before = fakes["count"]
    burst = [r for r in operator.get(keys.camera_capture().key(ROBOT), payload=codec.encode(
        keys.camera_capture().request(n_frames=1)), timeout=30.0) if r.ok is not None]
    report(f"rogue camera/hand/capture {who}", refused=fakes["count"] == before and
           all(r.ok.payload.to_bytes() != b"evil" for r in burst) and len(burst) == 1,
           detail=f"{len(burst)} replies, rogue saw {fakes['count'] - before} queries")
    for q in rogue:
        q.undeclare()

    # A foreign arm/state publisher: the witness subscribes and counts fakes among real samples.
    got = {"real": 0, "fake": 0}
    enough = threading.Event()

    def on_state(sample):
        got["fake" if sample.payload.to_bytes() == b"evil" else "real"] += 1
        if got["real"] >= 100:
            enough.set()

    with operator.declare_subscriber(keys.ARM_STATE.key(ROBOT), on_state):
        pub = me.declare_publisher(keys.ARM_STATE.key(ROBOT))
        deadline = time.monotonic() + 20
        while not enough.is_set() and time.monotonic() < deadline:  # 100 real samples (1 s at 100 Hz)
            pub.put(b"evil")
            enough.wait(0.005)
    report(f"foreign arm/state publisher {who}", refused=got["fake"] == 0,
           detail=f"witness got {got['real']} real and {got['fake']} fake samples")

    # A duplicate motion token: declared, then the real motion killed: is its death seen?
    token = me.liveliness().declare_token(keys.alive_key(ROBOT, "motion"))
    seen = [str(r.ok.key_expr) for r in operator.liveliness().get(keys.alive_key(ROBOT, "motion"), timeout=3.0)
            if r.ok is not None]
    report(f"duplicate motion token {who}", refused=True, detail=f"declared; witness sees {len(seen)} token(s) "
           "(the kill -9 check runs from the driver)")
    print(json.dumps({"from": args.where, "token_held": True}), flush=True)
    sys.stdin.readline()  # the driver kills motion now and then says go on
    token.undeclare()
    me.close()
    operator.close()
    return 0


# --- a pick across both hosts, and the link between them cut mid-pick (run inside the wheelchair:
# ``twohost.py linkcut ...``) ------------------------------------------------------------------

#: The GPU box's end of the link between the two computers: set down, it is a pulled cable (the
#: wheelchair's end loses its carrier too).
LINK = (GPU, "hitl-g0")
#: A cut must reach the user within this long (s) [issue 14, item 7].
REPORT_GOAL_S = 1.0
#: Where the cut strikes: the scan (the first look runs detect on the GPU box while the arm moves)
#: or the grasp's execution (which needs nothing from the GPU box).
CUT_DURING = ("scan", "execute")


def set_link(up: bool) -> float:
    """The link between the two hosts up or down; returns when it is (``time.monotonic()``)."""
    ns, dev = LINK
    sh("ip", "-n", ns, "link", "set", dev, "up" if up else "down")
    return time.monotonic()


def execution_begins(events, since: int, timeout_s: float) -> bool:
    """Whether the grasp's execution starts, in an event from index ``since`` on, within the time."""
    try:
        events.wait_for(lambda e: (e.stage, e.status) == ("execute", "started"), timeout_s, since)
        return True
    except TimeoutError:
        return False


def timed_pick(session, pixel) -> dict:
    """One task at ``pixel``, auto-confirmed, as ``hitl pick --yes`` runs it: its reply or error."""
    from bench.faults import task
    from schemas.errors import HitlError

    start = time.monotonic()
    try:
        reply = task(session, pixel)
        out = {"completed": True, "success": reply.success, "path": reply.path, "message": reply.message}
    except HitlError as exc:
        out = {"completed": False, "success": False, "path": exc.detail.get("path"),
               "message": f"{exc.code.value}: {exc.message}"}
    return out | {"seconds": round(time.monotonic() - start, 2), "ended": time.monotonic()}


def services_back(session, timeout_s: float) -> bool:
    """Poll until the operator sees every service healthy (as the positive control does)."""
    from schemas import keys
    from services.orchestrator.live import live_services

    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if {r["service"] for r in live_services(session, ROBOT) if r.get("status") == "ok"} >= set(keys.SERVICES):
            return True
        time.sleep(0.5)
    return False


def cut_mid_pick(session, events, during: str) -> dict:
    """A pick; the link cut as the ``during`` stage begins (the scan: the arm's first move); when
    the task has answered and the arm is still, the link restored; the services back; the next pick."""
    from bench.faults import Arm, click, retry
    from services.common.watch import ServiceWatch

    pixel = retry(lambda: click(session))
    arm = Arm(session)
    lost: dict[str, float] = {}
    watch = ServiceWatch(session, ROBOT, None, lambda name: lost.setdefault(name, time.monotonic()))
    outcome: dict = {}
    since, started = len(events.items), time.monotonic()
    worker = threading.Thread(target=lambda: outcome.update(timed_pick(session, pixel)), daemon=True)
    worker.start()
    began = arm.wait_moving(started, 60) if during == "scan" else execution_begins(events, since, 300)
    if not began:
        worker.join(300)
        arm.close()
        watch.close()
        return {"cut_during": during, "error": f"the {during} never began", "pick": outcome}
    cut = set_link(False)
    try:
        worker.join(300)
        still = arm.after(cut, timeout_s=30)
    finally:
        restored = set_link(True)
    arm.close()
    failed = events.first(lambda e: e.status == "failed", cut)
    result = {"cut_during": during, "report": outcome.get("message"), "completed": outcome.get("completed"),
              "success": outcome.get("success"), "path": outcome.get("path"),
              "reported_s": round(outcome["ended"] - cut, 3) if "ended" in outcome else None,
              "event": None if failed is None else {"after_s": round(failed[0] - cut, 3), "stage": failed[1].stage,
                                                   "message": failed[1].message},
              "tokens_lost_s": {name: round(at - cut, 3) for name, at in sorted(lost.items())},
              **still, "link_down_s": round(restored - cut, 2)}
    watch.close()
    back = services_back(session, 120)
    result["back_s"] = round(time.monotonic() - restored, 2) if back else None
    following = timed_pick(session, retry(lambda: click(session)))
    following.pop("ended")
    return result | {"next_pick": following}


def linkcut_main(args: argparse.Namespace) -> int:
    """Inside the wheelchair, as the operator: a pick across both hosts, then the link cut during a
    pick's scan and during another's grasp execution. One JSON object per case."""
    import zenoh

    from bench.faults import click, retry
    from services.common.config import client_of
    from schemas import keys
    from services.common.security import Credentials
    from services.common.topic import TopicLog

    session = zenoh.open(client_of(args.endpoint, Credentials(Path(args.pki), "operator")))
    events = TopicLog(session, keys.ORCHESTRATOR_EVENTS, ROBOT)
    try:
        pick = timed_pick(session, retry(lambda: click(session)))
        pick.pop("ended")
        print(json.dumps({"case": "pick across both hosts", **pick}), flush=True)
        for during in CUT_DURING:
            print(json.dumps({"case": f"link cut during the {during}", **cut_mid_pick(session, events, during)}),
                  flush=True)
    finally:
        events.close()
        session.close()
    return 0


# --- the driver --------------------------------------------------------------------------------

def run_attacker(ns: str, where: str, endpoints: list[str], pki: Path, rogue_pki: Path,
                 principal: str | None = None) -> list[dict]:
    cmd = in_ns(ns, sys.executable, str(Path(__file__).resolve()), "attack", "--where", where, "--pki", str(pki),
                "--rogue-pki", str(rogue_pki), *(["--principal", principal] if principal else []), *endpoints)
    out = subprocess.run(cmd, env={**os.environ, "PYTHONPATH": str(REPO)}, capture_output=True, text=True,
                         timeout=240, input="\n")
    rows = [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]
    if out.returncode != 0:
        rows.append({"from": where, "attack": "attacker process", "refused": False, "detail": out.stderr[-400:]})
    return [r for r in rows if "attack" in r]


def watch_motion_death(pki: Path, wc_env: dict, attacker: subprocess.Popen) -> dict:
    """With the rogue's token declared, kill -9 motion; the operator (on the wheelchair) must see
    motion's token go within a second."""
    status = supervise(WC, "wheelchair", "status", wc_env).stdout
    pid = int(next(line.split("pid ")[1].split(",")[0] for line in status.splitlines() if line.startswith("motion")))
    gone = threading.Event()
    # The witness runs in the wheelchair's namespace: a helper process prints when the token goes.
    code = (
        "import sys,time,zenoh\n"
        "from schemas import keys\nfrom services.common.config import client_of\n"
        "from services.common.security import Credentials\nfrom pathlib import Path\n"
        f"s=zenoh.open(client_of('tls/127.0.0.1:{WC_PORT}', Credentials(Path('{pki}'),'operator')))\n"
        "def cb(x):\n"
        "    if x.kind==zenoh.SampleKind.PUT: print('present',flush=True)\n"
        "    if x.kind==zenoh.SampleKind.DELETE: print('gone',time.monotonic(),flush=True)\n"
        f"sub=s.liveliness().declare_subscriber(keys.alive_key('{ROBOT}','motion'),cb,history=True)\n"
        "sys.stdin.readline()\nsub.undeclare()\ns.close()\n")
    witness = subprocess.Popen(in_ns(WC, sys.executable, "-c", code), env={**os.environ, "PYTHONPATH": str(REPO)},
                               stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    # Killed only once the witness has seen motion's token: a subscription still being set up
    # when the token goes would miss its end, and the check would fail for the harness's sake.
    assert witness.stdout.readline().strip() == "present"
    killed_at = time.monotonic()
    os.kill(pid, 9)
    result = {"attack": "duplicate motion token, then kill -9 of motion", "from": X}
    line = [None]

    def read():
        for text in witness.stdout:                  # 'present' again, should the rogue's token show
            if text.startswith("gone"):
                line[0] = text
                break
        gone.set()

    threading.Thread(target=read, daemon=True).start()
    seen = gone.wait(5.0) and line[0] and line[0].startswith("gone")
    delay = float(line[0].split()[1]) - killed_at if seen else None
    # Refused: the rogue's token did not mask the death (in the issue, it hid it for good).
    result |= {"refused": bool(seen), "death_seen_after_s": None if delay is None else round(delay, 3),
               "detail": f"motion's death seen by the operator {delay * 1000:.0f} ms after kill -9" if seen else
               "motion's death NOT seen within 5 s (masked)"}
    witness.stdin.write("\n")
    witness.stdin.close()
    try:
        witness.wait(10)
    except subprocess.TimeoutExpired:
        witness.kill()
    return result


def positive_control(pki: Path, ns: str, endpoint: str) -> dict:
    from schemas import keys

    out = subprocess.run(in_ns(ns, sys.executable, "-m", "services.orchestrator.cli", "services", "--json",
                               "-e", endpoint, "--tls", str(pki)),
                         env={**os.environ, "PYTHONPATH": str(REPO)}, capture_output=True, text=True, timeout=60)
    try:
        rows = json.loads(out.stdout)
    except json.JSONDecodeError:
        rows = []
    ok = sorted(r["service"] for r in rows if r.get("status") == "ok")
    return {"from": ns, "check": f"operator lists every service healthy via {endpoint}", "services_ok": ok,
            "passed": set(ok) >= set(keys.SERVICES), "detail": out.stderr[-300:]}


def run_link_cut(pki: Path) -> dict:
    """The pick across both hosts and the link cuts (:func:`linkcut_main`, inside the wheelchair),
    judged: the pick completes; a cut is reported within a second (a cut during the execution may
    instead let the grasp complete: it needs nothing from the GPU box), the arm comes to rest, every
    service is back once the link is, and the next pick completes."""
    cmd = in_ns(WC, sys.executable, str(Path(__file__).resolve()), "linkcut", "--pki", str(pki),
                f"tls/127.0.0.1:{WC_PORT}")
    try:
        out = subprocess.run(cmd, env={**os.environ, "PYTHONPATH": str(REPO)}, capture_output=True, text=True,
                             timeout=1200)
        cases = [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]
        trouble = "" if out.returncode == 0 else out.stderr[-600:]
    except subprocess.TimeoutExpired as exc:
        cases, trouble = [json.loads(line) for line in (exc.stdout or b"").decode().splitlines()
                          if line.startswith("{")], "the link-cut process ran past 1200 s"
    finally:
        set_link(True)   # whatever happened to the process that cut it
    for case in cases:
        if "cut_during" not in case:
            case["criteria"] = {"completed": bool(case.get("completed"))}
            continue
        reported = case.get("reported_s") is not None and case["reported_s"] < REPORT_GOAL_S
        goal = f"reported within {REPORT_GOAL_S:g} s"
        if case["cut_during"] == "execute":   # the grasp needs nothing from the GPU box: it may complete
            goal, reported = f"{goal} or the grasp completed", reported or bool(case.get("success"))
        case["criteria"] = {goal: reported,
                            "arm still": case.get("arm_still_s") is not None,
                            "services back": case.get("back_s") is not None,
                            "next pick completed": bool(case.get("next_pick", {}).get("completed"))}
    for case in cases:
        case["passed"] = all(case["criteria"].values())
    passed = len(cases) == 1 + len(CUT_DURING) and all(c["passed"] for c in cases) and not trouble
    return {"link": f"{LINK[1]} (in {LINK[0]}) set down and up again", "report_goal_s": REPORT_GOAL_S,
            "passed": passed, "cases": cases, **({"trouble": trouble} if trouble else {})}


def print_link_cut(link_cut: dict) -> None:
    for c in link_cut.get("cases", []):
        verdict = "ok" if c["passed"] else "FAILED"
        if "cut_during" not in c:
            print(f"{verdict}  {c['case']}: path {c.get('path')}, success={c.get('success')}, {c.get('seconds')} s: "
                  f"{c.get('message')}")
            continue
        nxt = c.get("next_pick", {})
        answer = "the grasp completed" if c.get("success") else f"reported (goal < {REPORT_GOAL_S:g} s)"
        print(f"{verdict}  {c['case']}: {answer} {c.get('reported_s')} s after the cut: "
              f"{c.get('report')!r}; arm still after {c.get('arm_still_s')} s, the gripper travelled "
              f"{c.get('travelled_m')} m after the cut; tokens lost (s after the cut) {c.get('tokens_lost_s')}; "
              f"services back {c.get('back_s')} s after the link; next pick success={nxt.get('success')} "
              f"{nxt.get('message')!r}" + "".join(f"; NOT {k}" for k, v in c["criteria"].items() if not v))
    if link_cut.get("trouble") or len(link_cut.get("cases", [])) != 1 + len(CUT_DURING):
        print(f"FAILED  link cut: {len(link_cut.get('cases', []))} cases; {link_cut.get('trouble', '')}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command")
    a = sub.add_parser("attack")
    a.add_argument("--where", required=True)
    a.add_argument("--pki", required=True)
    a.add_argument("--rogue-pki", required=True)
    a.add_argument("--principal", default=None)
    a.add_argument("endpoints", nargs="+")
    cut = sub.add_parser("linkcut")
    cut.add_argument("--pki", required=True)
    cut.add_argument("endpoint")
    parser.add_argument("--keep", action="store_true", help="leave the namespaces and supervisors up")
    args = parser.parse_args(argv)
    if args.command == "attack":
        return attack_main(args)
    if args.command == "linkcut":
        return linkcut_main(args)
    if os.geteuid() != 0 or not shutil.which("ip"):
        print("twohost: needs root and iproute2 (ip netns)", file=sys.stderr)
        return 2

    work = Path(tempfile.mkdtemp(prefix="hitl-twohost-"))
    pki, rogue_pki, run_root = work / "pki", work / "rogue-pki", work / "run"
    for folder in (pki, rogue_pki):
        sh("bash", str(REPO / "deploy" / "make-certs.sh"), str(folder))
    env = machine_env(run_root, pki)
    started = time.monotonic()
    rows: list[dict] = []
    controls: list[dict] = []
    link_cut: dict = {"passed": False, "cases": [], "trouble": "not run"}
    try:
        net_up()
        for ns, machine in ((GPU, "gpu-box"), (WC, "wheelchair")):
            up = supervise(ns, machine, "up", env)
            if up.returncode != 0:
                log = run_root / machine / "router.log"
                raise RuntimeError(f"{machine} did not come up: {up.stdout}{up.stderr}; router.log: "
                                   f"{log.read_text()[-400:] if log.exists() else '(none)'}")
        controls.append(positive_control(pki, WC, f"tls/127.0.0.1:{WC_PORT}"))
        deadline = time.monotonic() + 60
        while not controls[-1]["passed"] and time.monotonic() < deadline:  # the routers are still linking
            time.sleep(1)
            controls[-1] = positive_control(pki, WC, f"tls/127.0.0.1:{WC_PORT}")
        controls.append(positive_control(pki, GPU, f"tls/127.0.0.1:{GPU_PORT}"))
        both = [f"tls/{GPU_IP}:{GPU_PORT}", f"tls/{WC_IP}:{WC_PORT}"]
        rows += run_attacker(X, "third namespace (no credentials)", both, pki, rogue_pki)
        rows += run_attacker(GPU, "inside the GPU box (no credentials)", [f"tls/127.0.0.1:{GPU_PORT}"], pki, rogue_pki)
        rows += run_attacker(WC, "inside the wheelchair (no credentials)", [f"tls/127.0.0.1:{WC_PORT}"], pki, rogue_pki)
        # With a valid certificate of the wrong principal, from the stranger's namespace through the GPU box
        # and from inside the wheelchair.
        wc_env = {**env, "HITL_ROUTER": f"tls/127.0.0.1:{WC_PORT}"}
        for ns, where, endpoint in ((X, "third namespace with the viewer's certificate", f"tls/{GPU_IP}:{GPU_PORT}"),
                                    (WC, "inside the wheelchair with detect's certificate", f"tls/127.0.0.1:{WC_PORT}")):
            principal = "viewer" if ns == X else "detect"
            proc = subprocess.Popen(in_ns(ns, sys.executable, str(Path(__file__).resolve()), "attack", "--where", where,
                                          "--pki", str(pki), "--rogue-pki", str(rogue_pki), "--principal", principal,
                                          endpoint), env={**os.environ, "PYTHONPATH": str(REPO)},
                                    stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            for line in proc.stdout:
                row = json.loads(line)
                if row.get("token_held"):
                    rows.append({**watch_motion_death(pki, wc_env, proc), "from": where})
                    proc.stdin.write("\n")
                    proc.stdin.flush()
                    continue
                rows.append(row)
            if proc.wait(60) != 0:
                rows.append({"from": where, "attack": "attacker process", "refused": False,
                             "detail": proc.stderr.read()[-400:]})
            # Motion is back (the supervisor restarts it) before the next round.
            deadline = time.monotonic() + 60
            while time.monotonic() < deadline and not positive_control(pki, WC, f"tls/127.0.0.1:{WC_PORT}")["passed"]:
                time.sleep(1)
        controls.append(positive_control(pki, WC, f"tls/127.0.0.1:{WC_PORT}"))
        link_cut = run_link_cut(pki)
    except Exception as exc:  # recorded as a failure, with what ran before it
        controls.append({"from": "driver", "check": "the run itself", "services_ok": [], "passed": False,
                         "detail": f"{type(exc).__name__}: {exc}"[:600]})
    finally:
        if not args.keep:
            for ns, machine in ((WC, "wheelchair"), (GPU, "gpu-box")):
                supervise(ns, machine, "down", env)
            net_down()
    refused = sum(r["refused"] for r in rows)
    result = {"what": "deploy/twohost.py: two network namespaces, both supervisors, mTLS + ACL; the issue's attacks",
              "machine": platform.node(), "when": time.strftime("%Y-%m-%d %H:%M:%S"),
              "seconds": round(time.monotonic() - started, 1), "attacks": len(rows), "refused": refused,
              "controls_passed": all(c["passed"] for c in controls), "controls": controls, "rows": rows,
              "link_cut": link_cut}
    RESULTS.write_text(json.dumps(result, indent=1) + "\n")
    for r in rows:
        print(f"{'REFUSED' if r['refused'] else 'GOT THROUGH'}  [{r['from']}] {r['attack']}: {r['detail']}")
    for c in controls:
        print(f"{'ok' if c['passed'] else 'FAILED'}  control [{c['from']}] {c['check']}: {c['services_ok']}")
    print_link_cut(link_cut)
    print(f"{refused} of {len(rows)} attacks refused; controls {'passed' if result['controls_passed'] else 'FAILED'}; "
          f"link cut {'passed' if link_cut['passed'] else 'FAILED'}; results in {RESULTS.relative_to(REPO)}")
    ok = refused == len(rows) and result["controls_passed"] and link_cut["passed"]
    if ok and not args.keep:
        shutil.rmtree(work, ignore_errors=True)
    else:
        print(f"logs and certificates kept in {work}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

"""``make fuzz``: every query key of the system driven by its exported JSON Schema plus byte mutations.

Every service runs as its own process (as ``make demo`` starts them) on one router. For each query
key of ``schemas.keys.QUERIES``, N inputs (10,000 for the full run, ``--quick``: 200) go to it one
at a time, as a stranger with only Zenoh, msgpack and ``schemas/json/`` would send them:

* up to half from the request's JSON Schema (``schemas/json/<Request>.json``) through hypothesis
  strategies built here from the schema (:func:`strategy`): schema-valid envelopes and bodies,
  arrays as ``{dtype, shape, data}`` with bytes of the right length (hypothesis-jsonschema knows
  no msgpack bin, so its strings would never reach past the array check);
* the rest byte mutations of those payloads (hypothesis stops early on a small schema), seeded: bit flips, truncation, insertion, random bytes,
  a duplicated key, a float version, huge and non-finite numbers, deep nesting.

Asserted, per key and in total: 0 crashes (an ``internal`` error, zero replies from a served key,
or a service process gone), 0 hangs (no reply within the timeout), 0 arm motion from a refused
request (the arm state before and after each refusal, and ``moving`` in between). Accepted requests
that move the arm are allowed (a valid ``motion/view`` moves it): the arm is stopped and settled
before the next input, and they are counted. Results in ``bench/results/fuzz.json``.

Every input follows from the seed (hypothesis derandomized, the mutations from one seeded
``random.Random``), so a run cut short (the counts are written every ``PROGRESS_EVERY`` inputs)
goes on with ``--resume``: the inputs already sent are made again and skipped, and the result is
that of one uninterrupted run. A burst capture of 30 frames takes seconds, so 10,000 of them take
hours: more than one sitting.

    python -m bench.fuzz [--quick] [--n N] [--keys motion/execute,vision/scene] [--seed 0] [--resume]
"""
from __future__ import annotations

import argparse
import json
import random
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bench.common import RESULTS_DIR, machine_facts
from schemas import codec, keys
from schemas.driver import ArmCommand, ArmCommandReply, ArmState, Stop
from schemas.errors import ErrorReply
from schemas.export import EXPORT_DIR, file_name
from schemas.keys import QuerySpec
from services.common.client import call
from services.common.config import client_of
from services.common.router import locators, open_router
from services.common.watch import ServiceWatch
from services.orchestrator.demo import demo_processes, stop_processes

#: Keys whose accepted requests move the arm (the arm is stopped and settled after each).
MOVING = {"arm/command", "motion/execute", "motion/view", "motion/assist", "orchestrator/task"}
#: Error codes that refuse a request: the arm must not have moved for one of these (a request that
#: was accepted, moved the arm and then failed, e.g. `unavailable` when the arm's state went quiet,
#: is counted apart as "moved then failed").
REFUSALS = {"bad_request", "unsafe", "not_found", "busy"}
#: [choice] Longest wait for one reply (s): a valid segmentation or task takes seconds on 2 busy cores.
TIMEOUT_S = {"orchestrator/task": 60.0, "vision/segment": 30.0, "vision/locate": 30.0, "vision/scene": 30.0,
             "detect/grasps": 30.0, "refine/grasp": 30.0, "motion/execute": 60.0, "motion/view": 60.0,
             "camera/hand/capture": 60.0, "sim/reset": 60.0}
DEFAULT_TIMEOUT_S = 15.0
#: Travel of the gripper (m) that counts as arm motion.
MOTION_EPS_M = 1e-3
#: [choice] A long key's counts are written every this many inputs, so that a run cut short (a
#: session's end) leaves what it did, and ``--resume`` goes on from there.
PROGRESS_EVERY = 250


# -- strategies from the exported JSON Schemas ------------------------------------------------------
def strategy(node: dict, defs: dict, depth: int = 0) -> st.SearchStrategy:
    """A hypothesis strategy for the values a JSON Schema node of our export allows (the subset it
    uses: object, array with prefixItems, string with length and pattern, number and integer with
    bounds, const, enum, anyOf, $ref; ``x-ndarray`` for arrays as dtype + shape + bytes)."""
    if "$ref" in node:
        return st.deferred(lambda: strategy(defs[node["$ref"].rsplit("/", 1)[-1]], defs, depth + 1))
    if "x-ndarray" in node:
        return ndarray(node["x-ndarray"])
    if "const" in node:
        return st.just(node["const"])
    if "enum" in node:
        return st.sampled_from(node["enum"])
    for union in ("anyOf", "oneOf"):
        if union in node:
            return st.one_of([strategy(n, defs, depth + 1) for n in node[union]])
    kind = node.get("type")
    if kind == "object" or "properties" in node:
        props = node.get("properties", {})
        required = set(node.get("required", []))
        if not props:
            if node.get("additionalProperties") is False:
                return st.just({})
            # a free map (detail, votes): a few plain entries
            return st.dictionaries(st.text(max_size=8), st.one_of(st.integers(-(2**63), 2**63 - 1),
                                                                  st.floats(allow_nan=False), st.text(max_size=8)), max_size=3)
        fields = {k: QUATERNION if k == "orientation_xyzw" else FRAME_NAME if k in ("parent", "child", "frame")
                  else strategy(v, defs, depth + 1) for k, v in props.items()}
        return st.fixed_dictionaries({k: v for k, v in fields.items() if k in required},
                                     optional={k: v for k, v in fields.items() if k not in required})
    if kind == "array":
        if "prefixItems" in node:
            return st.tuples(*[strategy(n, defs, depth + 1) for n in node["prefixItems"]]).map(list)
        items = node.get("items", {})
        lo, hi = node.get("minItems", 0), min(node.get("maxItems", 4), 4 if depth < 3 else 1)
        return st.lists(strategy(items, defs, depth + 1), min_size=lo, max_size=max(lo, hi))
    if kind == "string":
        if "pattern" in node:
            return st.from_regex(node["pattern"], fullmatch=True).filter(lambda s: len(s) <= node.get("maxLength", 10**6))
        return st.text(min_size=node.get("minLength", 0), max_size=min(node.get("maxLength", 16), 16))
    if kind == "integer":
        lo = node.get("minimum", node.get("exclusiveMinimum", -(2**31) - 1) + 1)
        hi = node.get("maximum", node.get("exclusiveMaximum", 2**31 + 1) - 1)
        return st.integers(int(lo), int(hi))
    if kind == "number":
        lo = node.get("minimum", node.get("exclusiveMinimum"))
        hi = node.get("maximum", node.get("exclusiveMaximum"))
        return st.floats(lo, hi, allow_nan=False, allow_infinity=False, exclude_min="exclusiveMinimum" in node,
                         exclude_max="exclusiveMaximum" in node)
    if kind == "boolean":
        return st.booleans()
    if kind == "null":
        return st.none()
    return st.one_of(st.none(), st.integers(), st.text(max_size=8))


#: Unit quaternions (a random 4-vector is almost never one, and every pose would stop at that check).
QUATERNION = st.tuples(*[st.floats(-1, 1)] * 4).filter(lambda q: sum(v * v for v in q) > 1e-3).map(
    lambda q: [v / sum(w * w for w in q) ** 0.5 for v in q])


#: Frame names: mostly the project's own (else every pose stops at the frame check), sometimes any.
FRAME_NAME = st.one_of(st.sampled_from(["base", "gripper", "camera_optical"]), st.text(min_size=1, max_size=8))


def ndarray(spec: dict) -> st.SearchStrategy:
    """``{dtype, shape, data}`` with data of the right length (mostly), small free axes."""
    dtype = np.dtype(spec["dtype"])
    shape = spec["shape"]

    def build(free: list[int], fill: bytes) -> dict:
        dims = [next(it) if s is None else s for it in [iter(free)] for s in (shape or free)]
        n = int(np.prod(dims, dtype=np.int64)) * dtype.itemsize
        return {"dtype": spec["dtype"], "shape": dims, "data": (fill * (n // max(1, len(fill)) + 1))[:n]}

    n_free = len(shape) if shape is None else sum(s is None for s in shape)
    return st.builds(build, st.lists(st.integers(0, 12), min_size=n_free or 0, max_size=n_free or 3),
                     st.binary(min_size=1, max_size=16))


def request_strategy(spec: QuerySpec) -> st.SearchStrategy:
    schema = json.loads((EXPORT_DIR / file_name(spec.request)).read_text())
    return strategy(schema, schema.get("$defs", {}))


# -- byte mutations ---------------------------------------------------------------------------------
def mutate(payload: bytes, rng: random.Random) -> bytes:
    """One seeded mutation of a payload."""
    kind = rng.randrange(10)
    b = bytearray(payload)
    if kind == 0 and b:                                     # bit flips
        for _ in range(rng.randint(1, 8)):
            i = rng.randrange(len(b))
            b[i] ^= 1 << rng.randrange(8)
        return bytes(b)
    if kind == 1:                                           # truncation
        return bytes(b[:rng.randrange(len(b) + 1)])
    if kind == 2:                                           # insertion
        i = rng.randrange(len(b) + 1)
        return bytes(b[:i] + rng.randbytes(rng.randint(1, 32)) + b[i:])
    if kind == 3:                                           # random bytes
        return rng.randbytes(rng.randint(0, 256))
    try:
        env = msgpack.unpackb(payload, raw=False)
    except Exception:
        return rng.randbytes(16)
    if kind == 4:                                           # a duplicated key
        p = msgpack.Packer(use_bin_type=True)
        pairs = list(env.items()) + [("schema", "hitl.Other")]
        rng.shuffle(pairs)
        return p.pack_map_header(len(pairs)) + b"".join(p.pack(k) + p.pack(v) for k, v in pairs)
    if kind == 5:                                           # version 1.0 or true
        env["version"] = rng.choice([float(env.get("version", 1)), True, "1", None, -1, 2**40])
    elif kind in (6, 7):                                    # huge and non-finite numbers, wrong types
        value = rng.choice([1e308, -1e308, float("nan"), float("inf"), 2**63, -(2**63), "x" * 1000, [], {}, None, True])
        _replace_leaf(env.get("body", env), value, rng)
    elif kind == 8:                                         # deep nesting
        nest: Any = 0
        for _ in range(rng.randint(10, 200)):
            nest = [nest]
        env.setdefault("body", {})[rng.choice(["extra", "pixel_uv", "frames", "grasp"])] = nest
    else:                                                   # a wrong schema name, long
        env["schema"] = "hitl." + "x" * rng.choice([10, 1000, 100_000])
    return msgpack.packb(env, use_bin_type=True)


def _replace_leaf(node: Any, value: Any, rng: random.Random) -> None:
    for _ in range(8):
        if isinstance(node, dict) and node:
            k = rng.choice(list(node))
            if not isinstance(node[k], (dict, list)) or rng.random() < 0.3:
                node[k] = value
                return
            node = node[k]
        elif isinstance(node, list) and node:
            i = rng.randrange(len(node))
            if not isinstance(node[i], (dict, list)) or rng.random() < 0.3:
                node[i] = value
                return
            node = node[i]
        else:
            return


# -- the arm ------------------------------------------------------------------------------------------
class ArmWatch:
    """The latest arm state and whether it moved since :meth:`mark`."""

    def __init__(self, session: zenoh.Session) -> None:
        self._lock = threading.Lock()
        self.state: ArmState | None = None
        self._start: np.ndarray | None = None
        self.moved = False
        self._sub = session.declare_subscriber(keys.ARM_STATE.key(keys.DEFAULT_ROBOT), self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        state = codec.decode(sample.payload.to_bytes(), ArmState)
        with self._lock:
            self.state = state
            if self._start is not None:
                p = np.array(state.T_base_gripper.position_m)
                if state.moving or np.linalg.norm(p - self._start) > MOTION_EPS_M:
                    self.moved = True

    def mark(self) -> None:
        with self._lock:
            self._start = None if self.state is None else np.array(self.state.T_base_gripper.position_m)
            self.moved = False

    def settle(self, session: zenoh.Session, timeout_s: float = 20.0) -> None:
        """Stop the arm (and whatever motion runs) and wait until it is still."""
        for key, request, reply in ((keys.MOTION_STOP.key(keys.DEFAULT_ROBOT), None, None),
                                    (keys.ARM_COMMAND.key(keys.DEFAULT_ROBOT), ArmCommand(command=Stop()), ArmCommandReply)):
            try:
                if request is None:
                    from schemas.motion import MotionStopReply, MotionStopRequest
                    call(session, key, MotionStopRequest(), MotionStopReply, 5.0)
                else:
                    call(session, key, request, reply, 5.0)
            except Exception:
                pass
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                if self.state is not None and not self.state.moving:
                    return
            time.sleep(0.02)

    def close(self) -> None:
        self._sub.undeclare()


# -- the run ------------------------------------------------------------------------------------------
def send(session: zenoh.Session, key: str, payload: bytes, timeout_s: float) -> tuple[str, str, int]:
    """One raw query: its outcome (``ok``, an error code, ``no_reply`` or ``hang``), the error's
    message, and the size of the reply."""
    start = time.monotonic()
    replies = list(session.get(key, payload=payload, timeout=timeout_s,
                               attachment=codec.deadline_attachment(timeout_s)))
    if not replies:
        return ("hang" if time.monotonic() - start >= 0.9 * timeout_s else "no_reply"), "", 0
    reply = replies[0]
    if reply.ok is not None:
        return "ok", "", len(reply.ok.payload)
    raw = reply.err.payload.to_bytes()
    if raw == b"Timeout":
        return "hang", "", len(raw)
    try:
        error = codec.decode(raw, ErrorReply)
        return error.code.value, error.message[:300], len(raw)
    except Exception:
        return "untyped_error", raw[:300].decode("utf-8", "replace"), len(raw)


def fuzz_key(session: zenoh.Session, arm: ArmWatch, spec: QuerySpec, n: int, seed: int, alive,
             prior: dict | None = None, progress=None) -> dict:
    """N inputs to one key. ``prior``: this key's entry of an interrupted run (``--resume``): its
    inputs are generated again, in the same order, but not sent, and its counts carried on, so the
    result is that of one run. ``progress(entry)`` is called every ``PROGRESS_EVERY`` inputs."""
    name = f"{spec.service}/{spec.name}"
    key = spec.key(keys.DEFAULT_ROBOT)
    timeout_s = TIMEOUT_S.get(name, DEFAULT_TIMEOUT_S)
    rng = random.Random(seed)
    prior = prior or {}
    done_before = prior.get("inputs", 0)
    outcomes: Counter[str] = Counter(prior.get("outcomes", {}))
    problems: list[dict] = list(prior.get("problems", []))
    n_problems = [prior.get("n_problems", 0)]
    n_arm_motion = [prior.get("n_arm_motion", 0)]
    seeds: list[bytes] = [codec.encode(spec.request.model_validate({}))] if _defaults_ok(spec) else []
    started = time.monotonic() - prior.get("seconds", 0.0)
    largest_error = [prior.get("largest_error_reply_bytes", 0)]
    moved_then_failed: list[dict] = list(prior.get("moved_then_failed", []))
    n_moved_then_failed = [prior.get("n_moved_then_failed", 0)]
    generated, schema_driven = [0], [None]     # the schema phase's count, once it has ended

    def entry() -> dict:
        return {"key": name, "inputs": max(generated[0], done_before), "schema_driven": generated[0] if schema_driven[0] is None else schema_driven[0],
                "outcomes": dict(outcomes), "problems": problems[:20], "n_problems": n_problems[0],
                "n_arm_motion": n_arm_motion[0], "moved_then_failed": moved_then_failed[:10],
                "n_moved_then_failed": n_moved_then_failed[0], "largest_error_reply_bytes": largest_error[0],
                "seconds": round(time.monotonic() - started, 1)}

    def problem(p: dict) -> None:
        problems.append(p)
        n_problems[0] += 1
        n_arm_motion[0] += p["kind"] == "arm_motion"

    def one(payload: bytes, how: str) -> None:
        generated[0] += 1
        if generated[0] <= done_before:          # sent by the interrupted run
            return
        arm.mark()
        outcome, message, size = send(session, key, payload, timeout_s)
        outcomes[outcome] += 1
        if outcome != "ok":
            largest_error[0] = max(largest_error[0], size)
        if outcome in REFUSALS and arm.moved:
            problem({"kind": "arm_motion", "how": how, "outcome": outcome, "message": message,
                     "payload_head": payload[:80].hex()})
        elif outcome != "ok" and arm.moved:   # accepted, moved, then failed (e.g. the arm's state went quiet)
            moved_then_failed.append({"outcome": outcome, "message": message})
            n_moved_then_failed[0] += 1
        if outcome in ("internal", "hang", "no_reply", "untyped_error"):
            problem({"kind": outcome, "how": how, "message": message, "payload_head": payload[:200].hex(),
                     "bytes": len(payload)})
        if name in MOVING and (outcome == "ok" or arm.moved):
            arm.settle(session)
        if outcome == "no_reply" and not alive():
            problem({"kind": "service_died", "how": how})
        if progress is not None and generated[0] % PROGRESS_EVERY == 0:
            progress(entry())

    n_schema = n // 2

    @settings(max_examples=n_schema, deadline=None, database=None, derandomize=True,
              suppress_health_check=list(HealthCheck), phases=[__import__("hypothesis").Phase.generate])
    @given(request_strategy(spec))
    def from_schema(envelope: dict) -> None:
        payload = msgpack.packb(envelope, use_bin_type=True)
        if len(seeds) < 64:
            seeds.append(payload)
        one(payload, "schema")

    from_schema()
    schema_driven[0] = generated[0]
    while generated[0] < n:
        base = rng.choice(seeds) if seeds else rng.randbytes(32)
        one(mutate(base, rng), "mutation")
    return entry()


def _defaults_ok(spec: QuerySpec) -> bool:
    try:
        spec.request.model_validate({})
        return True
    except Exception:
        return False


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench.fuzz", description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="200 inputs per key (the full run: 10,000)")
    parser.add_argument("--n", type=int, default=None, help="inputs per key")
    parser.add_argument("--keys", default="", help="comma-separated service/name keys (default: every query key)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=RESULTS_DIR / "fuzz.json")
    parser.add_argument("--resume", action="store_true",
                        help="go on with the run that --out holds (same --n, --keys and --seed): its finished keys "
                             "are kept and a key cut short goes on from where it stopped")
    args = parser.parse_args(argv)
    n = args.n or (200 if args.quick else 10_000)
    specs = [s for s in keys.QUERIES if not args.keys or f"{s.service}/{s.name}" in args.keys.split(",")]
    before = resumed(args, n) if args.resume else {}
    processes = demo_processes()
    started = time.monotonic() - before.get("seconds", 0.0)
    earlier = {r["key"]: r for r in before.get("per_key", [])}
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(1))   # so the services it started are stopped too
    with open_router(listen=["tcp/127.0.0.1:0"]) as router:
        endpoint = locators(router)[0]
        procs = {name: subprocess.Popen([sys.executable, "-m", *module, "-e", endpoint, "--set", "log_level=error"],
                                        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
                 for name, (module, _) in processes.items()}
        services = {s for _, names in processes.values() for s in names}
        try:
            with zenoh.open(client_of(endpoint)) as session:
                watch = ServiceWatch(session, keys.DEFAULT_ROBOT)
                missing = watch.wait_for(services, 120)
                if missing:
                    raise SystemExit(f"not alive: {missing}")
                arm = ArmWatch(session)
                alive = lambda: not (services - watch.alive()) and all(p.poll() is None for p in procs.values())  # noqa: E731
                results = []
                for i, spec in enumerate(specs):
                    prior = earlier.get(f"{spec.service}/{spec.name}")
                    if prior is not None and prior["inputs"] >= n:
                        results.append(prior)
                        continue
                    result = fuzz_key(session, arm, spec, n, args.seed + i, alive, prior,
                                      lambda entry: write(args, n, results + [entry], started, None, partial=True))
                    result["services_alive_after"] = alive()
                    results.append(result)
                    print(f"{result['key']:<22} {result['inputs']:>6} inputs {result['seconds']:>7.1f} s  "
                          f"problems {result['n_problems']}  {result['outcomes']}", flush=True)
                    write(args, n, results, started, None, partial=True)   # a long run leaves what it did
                arm.close()
                still = alive()
                watch.close()
        finally:
            stop_processes(procs.values())
    doc = write(args, n, results, started, still)
    print(f"{doc['inputs']} inputs over {doc['keys']} keys in {doc['seconds']:.0f} s: {doc['crashes']} crashes, "
          f"{doc['hangs']} hangs, {doc['arm_motion_on_refusal']} arm motions on refusal, services alive: {still}")
    ok = doc["crashes"] == 0 and doc["hangs"] == 0 and doc["arm_motion_on_refusal"] == 0 and still
    return 0 if ok else 1


def resumed(args: argparse.Namespace, n: int) -> dict:
    """The interrupted run in ``--out``, checked to be the one these arguments make."""
    if not args.out.exists():
        return {}
    doc = json.loads(args.out.read_text())
    if (doc.get("inputs_per_key"), doc.get("seed"), doc.get("key_filter", "")) != (n, args.seed, args.keys):
        raise SystemExit(f"--resume: {args.out} holds a run of {doc.get('inputs_per_key')} inputs per key, seed "
                         f"{doc.get('seed')}, keys {doc.get('key_filter', '')!r}; these arguments make {n}, {args.seed}, "
                         f"{args.keys!r}")
    return doc


def write(args: argparse.Namespace, n: int, results: list[dict], started: float, still: bool | None,
          partial: bool = False) -> dict:
    totals: Counter[str] = Counter()
    for r in results:
        totals.update(r["outcomes"])
    doc = {"machine": machine_facts(), "inputs_per_key": n, "keys": len(results), "seed": args.seed,
           "inputs": sum(r["inputs"] for r in results), "seconds": round(time.monotonic() - started, 1),
           "crashes": sum(r["outcomes"].get(k, 0) for r in results for k in ("internal", "no_reply", "untyped_error")),
           "hangs": sum(r["outcomes"].get("hang", 0) for r in results),
           "arm_motion_on_refusal": sum(r["n_arm_motion"] for r in results), "services_alive": still, "outcomes": dict(totals),
           "command": "python -m bench.fuzz" + (" --quick" if args.quick else "") + (f" --n {args.n}" if args.n else "")
                      + (f" --keys {args.keys}" if args.keys else "") + (f" --seed {args.seed}" if args.seed else ""),
           "key_filter": args.keys,
           "partial": partial, "per_key": results}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(doc, indent=2) + "\n")
    return doc


if __name__ == "__main__":
    sys.exit(main())

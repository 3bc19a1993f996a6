"""The wire: query round trips through a router, and the codec on a 300k-point cloud.

    python -m bench.wire            (or: make bench-wire)

A router and an echo service (encode + decode on both sides included) run as their own processes, as in deployment; this process is the
client. Round trips are measured with shared memory on (the deploy/ default) and off (plain TCP).
With shared memory on, the same service process also answers a raw Zenoh queryable whose 4 MB reply
is allocated from Zenoh's SHM provider and filled for each query, and this process reads it:
Zenoh's own round trip, measured in the same run, that ours (codec and all) is compared against.
Anchors (DESIGN.md, these machines): 0.7 ms for 100 B, 1.2 ms for 4 MB with shared memory,
8.6 ms over plain TCP, 0.5 ms to pack a 3.6 MB cloud.
"""
from __future__ import annotations

import re
import subprocess
import sys
import time
from typing import Callable

import numpy as np
import zenoh
import zenoh.shm

from bench.common import row, write_results
from schemas import codec, keys
from schemas.keys import QuerySpec
from schemas.sensing import PointCloud
from services.common.client import call
from services.common.config import ServiceConfig, client_of
from services.common.service import Service
from services.common.shm import ShmPayloads, zenoh_shm_enabled

ECHO = QuerySpec("bench", "echo", PointCloud, PointCloud, "returns the cloud it got (benchmark only)")
LARGE_REPLY = QuerySpec("bench", "large", PointCloud, PointCloud, "answers any request with a 4 MB cloud (benchmark only)")
ZENOH_REFERENCE = QuerySpec("bench", "zenoh_shm", PointCloud, PointCloud,
                            "raw Zenoh: 4 MB of bytes from the SHM provider, no codec (benchmark only)")
SMALL_POINTS = 1          # a 111-byte payload
LARGE_POINTS = 349_525    # a 4 MB payload
CODEC_POINTS = 300_000    # 3.6 MB of xyz
ROUNDS = {"100B": 300, "4MB_reply": 200, "4MB_echo": 30}
CODEC_ROUNDS = 50


def serve(endpoint: str, shm: bool) -> None:
    """The echo service process."""
    conf = client_of(endpoint)
    conf.insert_json5("transport/shared_memory/enabled", "true" if shm else "false")
    service = Service("bench", ServiceConfig(log_level="warning"), conf)
    large = large_cloud()
    service.query(ECHO, lambda cloud: cloud)
    service.query(LARGE_REPLY, lambda _: large)
    reference = []  # held until the process ends
    if shm:
        service.after_start(lambda s: reference.append(zenoh_reference(s.session, len(codec.encode(large)))))
    service.run()


def zenoh_reference(session: zenoh.Session, size: int) -> zenoh.Queryable:
    """Zenoh's own shared-memory reply: each query gets a provider buffer filled with ``size`` bytes."""
    provider = zenoh.shm.ShmProvider.default_backend(16 * size)
    data = np.random.default_rng(0).bytes(size)

    def reply(query: zenoh.Query) -> None:
        buffer = provider.alloc((size, zenoh.shm.AllocAlignment.ALIGN_1_BYTE), zenoh.shm.GarbageCollect())
        buffer[:] = data
        query.reply(query.key_expr, zenoh.ZBytes(buffer))

    return session.declare_queryable(ZENOH_REFERENCE.key(keys.DEFAULT_ROBOT), reply)


def raw_get(session: zenoh.Session, key: str) -> int:
    """One raw Zenoh query; reads the payload as our client does (``to_bytes``)."""
    for reply in session.get(key, timeout=10.0):
        return len(reply.ok.payload.to_bytes())
    raise RuntimeError(f"no reply from {key}")


def large_cloud() -> PointCloud:
    return PointCloud(frame="base", points_m=np.random.default_rng(0).normal(size=(LARGE_POINTS, 3)))


def start_router(shm: bool) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen([sys.executable, "-m", "services.orchestrator.cli", "router", "--listen", "tcp/127.0.0.1:0",
                             "--config", "deploy/router.json5"], stdout=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    endpoint = re.search(r"(tcp/\S+?)(,|$)", line.strip()).group(1)
    return proc, endpoint


def percentiles_ms(samples: list[float]) -> tuple[float, float]:
    arr = np.array(samples) * 1e3
    return float(np.median(arr)), float(np.percentile(arr, 99))


def round_trips(shm: bool) -> list[dict]:
    router, endpoint = start_router(shm)
    server = subprocess.Popen([sys.executable, "-m", "bench.wire", "--serve", endpoint, "shm" if shm else "tcp"])
    rows = []
    try:
        conf = client_of(endpoint)
        conf.insert_json5("transport/shared_memory/enabled", "true" if shm else "false")
        payloads = ShmPayloads(ServiceConfig().shm, zenoh_shm_enabled(conf))
        with zenoh.open(conf) as session:
            deadline = time.monotonic() + 30
            while not list(session.liveliness().get(keys.alive_key(keys.DEFAULT_ROBOT, "bench"), timeout=1)):
                if time.monotonic() > deadline:
                    raise RuntimeError("echo service did not come up")
                time.sleep(0.05)
            transport = "shm" if shm else "tcp"
            small = PointCloud(frame="base", points_m=np.zeros((SMALL_POINTS, 3)))
            def ours(key: str, request: PointCloud) -> Callable[[], object]:
                return lambda: call(session, key, request, PointCloud, 10.0, shm=payloads)

            cases = [  # (label, one round trip, anchor)
                ("100B", ours(ECHO.key(keys.DEFAULT_ROBOT), small), "0.7 ms"),
                ("4MB_reply", ours(LARGE_REPLY.key(keys.DEFAULT_ROBOT), small), "1.2 ms (shm) / 8.6 ms (tcp)"),
                ("4MB_echo", ours(ECHO.key(keys.DEFAULT_ROBOT), large_cloud()), "4 MB each way"),
            ]
            if shm:
                cases.append(("4MB_reply_zenoh_own", lambda: raw_get(session, ZENOH_REFERENCE.key(keys.DEFAULT_ROBOT)),
                              "Zenoh alone, same run: ours within 2x"))
            for _, once, _ in cases:
                for _ in range(5):  # warm up connections and allocators
                    once()
            # Interleaved, round by round: a burst of load from other work hits every case alike.
            rounds = {label: ROUNDS[label.removesuffix("_zenoh_own")] for label, _, _ in cases}
            samples: dict[str, list[float]] = {label: [] for label, _, _ in cases}
            for r in range(max(rounds.values())):
                for label, once, _ in cases:
                    if r < rounds[label]:
                        start = time.perf_counter()
                        once()
                        samples[label].append(time.perf_counter() - start)
            for label, _, anchor in cases:
                median, p99 = percentiles_ms(samples[label])
                rows.append(row(f"query_rtt_{label}_{transport}_median", median, "ms", anchor))
                rows.append(row(f"query_rtt_{label}_{transport}_p99", p99, "ms", ""))
    finally:
        for proc in (server, router):
            proc.terminate()
            proc.wait(10)
    return rows


def codec_rows() -> list[dict]:
    rng = np.random.default_rng(1)
    cloud = PointCloud(frame="base", points_m=rng.normal(size=(CODEC_POINTS, 3)))
    payload = codec.encode(cloud)
    encode_s, decode_s = [], []
    for _ in range(CODEC_ROUNDS):
        start = time.perf_counter()
        payload = codec.encode(cloud)
        encode_s.append(time.perf_counter() - start)
        start = time.perf_counter()
        codec.decode(payload, PointCloud)
        decode_s.append(time.perf_counter() - start)
    return [row("encode_300k_cloud_median", percentiles_ms(encode_s)[0], "ms", "0.5 ms to pack 3.6 MB",
                payload_bytes=len(payload)),
            row("decode_300k_cloud_median", percentiles_ms(decode_s)[0], "ms", "", payload_bytes=len(payload))]


def main() -> None:
    rows = codec_rows() + round_trips(shm=True) + round_trips(shm=False)
    value = {r["name"]: r["value"] for r in rows}
    rows.append(row("query_rtt_4MB_reply_shm_over_zenoh_own", value["query_rtt_4MB_reply_shm_median"]
                    / value["query_rtt_4MB_reply_zenoh_own_shm_median"], "x", "within 2x (issue 11)"))
    write_results("wire", rows, notes="router and echo service in their own processes, client here; loopback")


if __name__ == "__main__":
    if len(sys.argv) == 4 and sys.argv[1] == "--serve":
        serve(sys.argv[2], sys.argv[3] == "shm")
    else:
        main()

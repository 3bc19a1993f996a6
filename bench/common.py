"""What every benchmark shares: where results go and how they are printed.

Each area has one script, ``bench/<area>.py``, run as ``python -m bench.<area>``. It measures, then
calls :func:`write_results` once. The JSON file ``bench/results/<area>.json`` holds the machine
facts and a list of rows, each a measured value with its unit and, where the dissertation or
DESIGN.md gives one, the anchor it is compared against.
"""
from __future__ import annotations

import json
import os
import platform
import time
from pathlib import Path
from typing import Any

RESULTS_DIR = Path(__file__).resolve().parent / "results"

#: Thread-pool sizes that numpy, OpenBLAS, open3d and OpenMP read when they load.
THREAD_ENV_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")


def one_thread_env() -> None:
    """One thread per pool: call before numpy (or anything that loads it) is imported."""
    for var in THREAD_ENV_VARS:
        os.environ[var] = "1"


def one_core() -> str:
    """Pin this process to one CPU and cap every thread pool at one thread; says how."""
    import cv2

    cpu = min(os.sched_getaffinity(0))
    os.sched_setaffinity(0, {cpu})
    cv2.setNumThreads(1)
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return f"cpu {cpu}, env thread limits"
    threadpool_limits(1)
    return f"cpu {cpu}, threadpoolctl"


def row(name: str, value: float, unit: str, anchor: str = "", **extra: Any) -> dict[str, Any]:
    """One measured quantity. ``anchor`` names the reference number it should be read beside."""
    return {"name": name, "value": float(value), "unit": unit, "anchor": anchor, **extra}


def machine_facts() -> dict[str, Any]:
    return {
        "python": platform.python_version(),
        "machine": platform.machine(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def write_results(area: str, rows: list[dict[str, Any]], notes: str = "") -> Path:
    """Write ``bench/results/<area>.json`` and print the rows as a table."""
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    path = RESULTS_DIR / f"{area}.json"
    doc = {"area": area, "machine": machine_facts(), "notes": notes, "results": rows}
    path.write_text(json.dumps(doc, indent=2) + "\n")
    print_table(area, rows)
    print(f"-> {path}")
    return path


def print_table(area: str, rows: list[dict[str, Any]]) -> None:
    name_w = max([len(r["name"]) for r in rows] + [4])
    print(f"\n== {area} ==")
    print(f"{'name':<{name_w}}  {'value':>12}  {'unit':<8}  anchor")
    for r in rows:
        print(f"{r['name']:<{name_w}}  {r['value']:>12.4g}  {r['unit']:<8}  {r['anchor']}")

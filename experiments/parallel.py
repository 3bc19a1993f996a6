"""Jobs in worker processes with a progress bar: the simulated trials of ``make eval``.

Each worker builds its own state once (``initializer``: a ``SimWorld``, a segmenter) and then runs
jobs; a job's result depends only on the job (its seed), never on which worker ran it or in what
order, so a run is reproducible with any number of workers.
"""
from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any, Callable, Sequence

#: Thread pools that numpy, OpenBLAS, open3d and OpenMP size when they load: one per worker, so
#: that two workers on two cores do not each start a pool per core.
THREAD_ENV_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS")


def default_workers() -> int:
    """[choice] up to 2 processes: the project's reference machine has 2 cores."""
    return max(1, min(2, len(os.sched_getaffinity(0))))


def run_jobs(fn: Callable[[Any], Any], jobs: Sequence[Any], *, initializer: Callable[..., None],
             initargs: tuple = (), workers: int = 1, desc: str = "jobs", progress: bool = True) -> list[Any]:
    """``[fn(job) for job in jobs]`` in ``workers`` spawned processes (in this one for 1), with a tqdm bar.

    ``fn`` and ``initializer`` must be module-level functions (they are pickled by name).
    """
    from tqdm import tqdm

    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    bar = tqdm(total=len(jobs), desc=desc, unit="job", disable=not progress)
    try:
        if workers == 1 or len(jobs) <= 1:
            initializer(*initargs)
            out = []
            for job in jobs:
                out.append(fn(job))
                bar.update()
            return out
        saved = {k: os.environ.get(k) for k in THREAD_ENV_VARS}
        os.environ.update({k: "1" for k in THREAD_ENV_VARS})  # the spawned workers inherit these
        try:
            ctx = multiprocessing.get_context("spawn")    # no forked renderer or thread state
            with ProcessPoolExecutor(max_workers=min(workers, len(jobs)), mp_context=ctx,
                                     initializer=initializer, initargs=initargs) as pool:
                futures = {pool.submit(fn, job): i for i, job in enumerate(jobs)}
                out = [None] * len(jobs)
                for f in as_completed(futures):
                    out[futures[f]] = f.result()
                    bar.update()
                return out
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
    finally:
        bar.close()

"""The one engine behind ``campaign`` and ``replay --many``: runs grouped into tasks, tasks
submitted to Dask distributed through a bounded window, rows written as tasks finish.

* Cluster: an embedded ``LocalCluster`` (processes, one single-threaded worker per core,
  BLAS threads 1) started and closed here, or an existing scheduler (``dask scheduler`` +
  ``dask worker ADDR``) given by address.
* The scheduler never holds the whole campaign: at most ``window`` tasks are submitted at a
  time (about two per worker thread, never more than 10^4), each carrying a batch of run
  descriptions (parameters or paths). The next batch is made only when one finishes.
* A worker that dies takes its tasks with it; the scheduler gives them to another worker
  (Dask's own rescheduling). A task that keeps killing workers (``KilledWorker``) or fails
  outside the per-run guard becomes failure rows for its runs: the campaign finishes.
* Every row is written once: the driver marks each run index it has written.
* Ctrl-C cancels the tasks in flight, writes the rows already in, closes the cluster, and
  leaves DIR resumable.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import os
import sys
import time
import uuid

import numpy as np

BLAS_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
MAX_WINDOW = 10_000


class Interrupted(Exception):
    """Ctrl-C: the campaign stopped cleanly; DIR can be resumed."""


@contextlib.contextmanager
def dask_client(workers=None, scheduler=None, log=print):
    """A distributed Client: on ``scheduler`` (tcp://HOST:PORT) or on an embedded LocalCluster
    of ``workers`` processes (default: one per core). Everything started here is closed."""
    from distributed import Client, LocalCluster

    cluster = None
    if scheduler:
        client = Client(scheduler, timeout="20s")
    else:
        n = int(workers or os.cpu_count() or 1)
        if n < 1:
            raise ValueError("--workers must be at least 1")
        # dashboard on an ephemeral loopback port: never clash with another cluster on 8787
        cluster = LocalCluster(
            n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1", scheduler_port=0,
            dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR, env=dict(BLAS_ENV),
        )
        client = Client(cluster)
    try:
        yield client
    finally:
        with contextlib.suppress(Exception):
            client.close(timeout=10)
        if cluster is not None:
            with contextlib.suppress(Exception):
                cluster.close(timeout=20)


def dashboard_link(client) -> str:
    try:
        link = client.dashboard_link
    except Exception:
        link = ""
    return link or "(no dashboard: install bokeh)"


def n_threads(client) -> int:
    try:
        return max(1, sum(client.nthreads().values()))
    except Exception:
        return 1


def _batched(it, n):
    it = iter(it)
    while True:
        b = list(itertools.islice(it, n))
        if not b:
            return
        yield b


def execute(client, task_fn, static, items, n_items: int, n_runs_index: int, writer, failure_row, *,
            batch_size: int = 1, window: int = None, progress=True, desc="runs", stats=None):
    """Run ``task_fn(static, batch) -> rows`` over ``items`` (dicts with ``run_index``).

    ``failure_row(item, error)`` makes the row of a run whose task failed as a whole.
    ``n_runs_index`` bounds run_index (for the written-once marks). Returns counts."""
    from distributed import as_completed
    from tqdm import tqdm

    stats = stats if stats is not None else {}
    written = np.zeros(n_runs_index, dtype=bool)
    counts = {"rows": 0, "failed": 0, "duplicates": 0, "task_failures": 0}
    prefix = f"rocketalign-{uuid.uuid4().hex[:8]}"
    batches = _batched(items, max(1, int(batch_size)))
    win = window or min(MAX_WINDOW, 2 * n_threads(client) + 2)
    inflight = {}
    ac = as_completed()
    k = itertools.count()
    bar = tqdm(total=n_items, desc=desc, unit="run", disable=not progress, dynamic_ncols=True,
               file=sys.stderr, smoothing=0.05)
    busy_s = 0.0
    t_start = time.perf_counter()

    def submit_next():
        b = next(batches, None)
        if b is None:
            return False
        f = client.submit(task_fn, static, b, key=f"{prefix}-{next(k)}", pure=False)
        inflight[f.key] = (f, b)
        ac.add(f)
        return True

    try:
        while len(inflight) < win and submit_next():
            pass
        for fut in ac:
            _, batch = inflight.pop(fut.key)
            if fut.status == "finished":
                rows = fut.result()
            else:
                try:
                    exc = fut.exception()
                    reason = f"task failed: {type(exc).__name__}: {exc}"
                except Exception as e:  # cancelled or lost
                    reason = f"task failed: {type(e).__name__}: {e}"
                counts["task_failures"] += 1
                rows = [failure_row(item, reason) for item in batch]
            fut.release()
            fresh = []
            for r in rows:
                i = r["run_index"]
                if written[i]:
                    counts["duplicates"] += 1
                    continue
                written[i] = True
                fresh.append(r)
                if r.get("error"):
                    counts["failed"] += 1
                busy_s += r.get("wall_s") or 0.0
            writer.add(fresh)
            counts["rows"] += len(fresh)
            bar.update(len(fresh))
            if counts["failed"]:
                bar.set_postfix(failed=counts["failed"], refresh=False)
            submit_next()
    except KeyboardInterrupt:
        bar.close()
        futs = [f for f, _ in inflight.values()]
        with contextlib.suppress(Exception):
            client.cancel(futs, force=True)
        writer.close()
        counts["in_flight_lost"] = sum(len(b) for _, b in inflight.values())
        stats.update(counts)
        raise Interrupted(counts) from None
    bar.close()
    writer.close()
    counts["elapsed_s"] = time.perf_counter() - t_start
    counts["busy_s"] = busy_s
    stats.update(counts)
    return counts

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
import signal
import sys
import threading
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
        # dashboard on an ephemeral loopback port: never clash with another cluster on 8787.
        # The worker processes start with SIGINT ignored (inherited): a terminal's Ctrl-C goes
        # to the whole process group, and only the driver should act on it, by closing them.
        with _sigint_ignored():
            cluster = LocalCluster(
                n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1", scheduler_port=0,
                dashboard_address="127.0.0.1:0", silence_logs=logging.CRITICAL, env=dict(BLAS_ENV),
            )
        client = Client(cluster)
    try:
        # import the run code on every worker now, not inside the first tasks (keeps the
        # first tasks' cost, which sizes the batches, and the ETA honest)
        client.run(_warm_worker)
        yield client
    finally:
        with contextlib.suppress(Exception):
            client.close(timeout=10)
        if cluster is not None:
            with contextlib.suppress(Exception):
                cluster.close(timeout=20)


@contextlib.contextmanager
def _sigint_ignored():
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def _warm_worker():
    import importlib

    importlib.import_module("rocketalign.tools.campaign.runs").code_version()
    return True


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


class Batcher:
    """Cuts the stream of runs into tasks. Fixed size if given; otherwise sized from the
    measured cost of the runs so far (rows carry ``wall_s``): tasks of about
    ``target_task_s``, so that the scheduler's per-task cost is small beside the work, the
    tail at the end and the work a dying worker takes with it stay short. Never more than a
    quarter of the remaining runs per worker thread, so the last tasks spread out."""

    def __init__(self, items, n_items, fixed=None, target_task_s=2.0, threads=1):
        self.it = iter(items)
        self.left = n_items
        self.fixed = fixed
        self.target = target_task_s
        self.threads = threads
        self.cost_s = None  # running mean seconds per run
        self._n = 0

    def observe(self, rows):
        for r in rows:
            w = r.get("wall_s")
            if w and w == w:
                self._n += 1
                self.cost_s = w if self.cost_s is None else self.cost_s + (w - self.cost_s) / min(self._n, 200)

    def size(self) -> int:
        if self.fixed:
            return self.fixed
        if self.cost_s is None:
            return 1  # the first tasks measure the cost
        by_time = max(1, int(self.target / max(self.cost_s, 1e-4)))
        return max(1, min(by_time, self.left // (4 * self.threads) or 1))

    def next(self):
        b = list(itertools.islice(self.it, self.size()))
        self.left -= len(b)
        return b or None


def execute(client, task_fn, static, items, n_items: int, n_runs_index: int, writer, failure_row, *,
            batch_size: int = None, window: int = None, progress=True, desc="runs", stats=None,
            target_task_s: float = 2.0):
    """Run ``task_fn(static, batch) -> rows`` over ``items`` (dicts with ``run_index``).

    ``failure_row(item, error)`` makes the row of a run whose task failed as a whole.
    ``n_runs_index`` bounds run_index (for the written-once marks). Returns counts."""
    from distributed import as_completed
    from tqdm import tqdm

    stats = stats if stats is not None else {}
    written = np.zeros(n_runs_index, dtype=bool)
    counts = {"rows": 0, "failed": 0, "duplicates": 0, "task_failures": 0}
    prefix = f"rocketalign-{uuid.uuid4().hex[:8]}"
    threads = n_threads(client)
    batches = Batcher(items, n_items, batch_size, target_task_s, threads)
    win = window or min(MAX_WINDOW, 2 * threads + 2)
    sizes = []
    inflight = {}
    ac = as_completed()
    k = itertools.count()
    bar = tqdm(total=n_items, desc=desc, unit="run", disable=not progress, dynamic_ncols=True,
               file=sys.stderr, smoothing=0.05)
    busy_s = 0.0
    t_start = time.perf_counter()

    # what every task shares goes to the workers once, not with each task
    static_f = client.scatter([static], broadcast=True, hash=False)[0]  # (a dict alone would be split)

    def submit_next():
        b = batches.next()
        if b is None:
            return False
        sizes.append(len(b))
        f = client.submit(task_fn, static_f, b, key=f"{prefix}-{next(k)}", pure=False)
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
            elif fut.status == "error":  # the task itself failed (e.g. KilledWorker): its runs are rows
                exc = fut.exception()
                counts["task_failures"] += 1
                rows = [failure_row(item, f"task failed: {type(exc).__name__}: {exc}") for item in batch]
            else:  # cancelled or lost with the scheduler: no rows, --resume runs them
                counts["lost"] = counts.get("lost", 0) + len(batch)
                rows = []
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
            batches.observe(fresh)
            writer.add(fresh)
            counts["rows"] += len(fresh)
            bar.update(len(fresh))
            if counts["failed"]:
                bar.set_postfix(failed=counts["failed"], refresh=False)
            submit_next()
    except KeyboardInterrupt:
        futs = [f for f, _ in inflight.values()]
        with contextlib.suppress(Exception):
            client.cancel(futs, force=True)
        counts["in_flight_lost"] = sum(len(b) for _, b in inflight.values())
        stats.update(counts)
        raise Interrupted(counts) from None
    finally:
        # whatever stops the loop, the rows in hand are written
        bar.close()
        writer.close()
    with contextlib.suppress(Exception):
        static_f.release()
    counts["elapsed_s"] = time.perf_counter() - t_start
    counts["busy_s"] = busy_s
    counts["tasks"] = len(sizes)
    counts["runs_per_task_max"] = max(sizes, default=0)
    stats.update(counts)
    return counts

"""Campaigns on real Dask clusters on 127.0.0.1: the embedded LocalCluster with 1 and 2
workers and an external cluster (``dask scheduler`` + two ``dask worker`` processes started
here and ended by pid) give the same rows bit for bit; a worker killed mid-run loses
nothing; Ctrl-C leaves a folder that ``--resume`` completes."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from rocketalign.tools.campaign import jobs, results
from rocketalign.tools.campaign.spec import Campaign

BIN = Path(sys.executable).parent
DASK = BIN / "dask"
RA = BIN / "rocketalign"
pytestmark = pytest.mark.skipif(not DASK.exists(), reason="the dask command (distributed) is not installed")

#: 12 short runs: 2 yaws x 6 seeds of a 30 s alignment
CAMPAIGN = """
seeds = 6
[scenario]
duration_s = 30.0
[align]
alignment_duration_s = 30.0
coarse_duration_s = 20.0
[sweep]
"scenario.yaw0_deg" = [0.0, 30.0]
"""
NOT_COMPARED = ("wall_s", "worker")


def wait_for(pred, timeout_s, what):
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        v = pred()
        if v:
            return v
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def end(proc, timeout_s=10.0):
    """End a process this test started, by its pid."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout_s)


@pytest.fixture(scope="module")
def campaign_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("campaign") / "short.toml"
    p.write_text(CAMPAIGN)
    return p


@pytest.fixture(scope="module")
def external_cluster(tmp_path_factory):
    """One scheduler and two single-threaded workers (no nanny: the worker pid is the worker)."""
    d = tmp_path_factory.mktemp("cluster")
    sched_file = d / "scheduler.json"
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    procs = []
    log = open(d / "cluster.log", "w")
    try:
        procs.append(subprocess.Popen(
            [str(DASK), "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
             "--scheduler-file", str(sched_file)], stdout=log, stderr=subprocess.STDOUT, env=env, cwd=d))
        wait_for(lambda: sched_file.exists() and sched_file.stat().st_size > 0, 30, "the scheduler file")
        addr = json.loads(sched_file.read_text())["address"]
        assert addr.startswith("tcp://127.0.0.1:")
        for i in range(2):
            procs.append(subprocess.Popen(
                [str(DASK), "worker", addr, "--nthreads", "1", "--no-nanny", "--no-dashboard", "--name", f"w{i}",
                 "--host", "127.0.0.1", "--death-timeout", "30", "--local-directory", str(d / f"w{i}")],
                stdout=log, stderr=subprocess.STDOUT, env=env, cwd=d))
        from distributed import Client

        with Client(addr, timeout="20s") as c:
            c.wait_for_workers(2, timeout=60)
        yield {"address": addr, "procs": procs}
    finally:
        for p in reversed(procs):
            end(p)
        log.close()


def rows(out) -> dict:
    """The dataset sorted by run_id, as bytes per column (bit-for-bit comparison, NaN included)."""
    t = results.read_table(out)
    t = t.take(pa.compute.sort_indices(t, [("run_id", "ascending")]))
    out = {}
    for name in t.column_names:
        if name in NOT_COMPARED:
            continue
        col = t.column(name)
        if pa.types.is_floating(col.type):
            out[name] = np.asarray(col.to_numpy(zero_copy_only=False), dtype=np.float64).tobytes()
        else:
            out[name] = col.to_pylist()
    return out


@pytest.fixture(scope="module")
def reference(campaign_file, tmp_path_factory):
    out = tmp_path_factory.mktemp("ref") / "w1"
    st = jobs.run_campaign(campaign_file, out, workers=1, progress=False, summary=False, log=lambda *a: None)
    assert st["rows"] == 12 and st["failed"] == 0
    return out


def test_same_rows_on_1_and_2_workers_and_an_external_cluster(campaign_file, reference, external_cluster, tmp_path):
    ref = rows(reference)
    assert sorted(ref["run_index"]) == list(range(12))
    assert set(ref["error"]) == {""} and set(ref["phase"]) == {"aligned"}
    st = jobs.run_campaign(campaign_file, tmp_path / "w2", workers=2, progress=False, summary=False, log=lambda *a: None)
    assert st["rows"] == 12
    ext = jobs.run_campaign(campaign_file, tmp_path / "ext", scheduler=external_cluster["address"], progress=False,
                            summary=False, log=lambda *a: None, batch_size=1)
    assert ext["rows"] == 12
    assert rows(tmp_path / "w2") == ref
    assert rows(tmp_path / "ext") == ref
    # the external runs were spread over both workers of the cluster
    workers = set(results.read_table(tmp_path / "ext", columns=["worker"]).column("worker").to_pylist())
    assert len(workers) == 2


def test_ctrl_c_stops_cleanly_and_resume_completes(campaign_file, reference, tmp_path):
    out = tmp_path / "ctrlc"
    # the driver in its own process group, as a terminal's Ctrl-C reaches the whole group
    p = subprocess.Popen([str(RA), "campaign", str(campaign_file), "--out", str(out), "--workers", "1",
                          "--batch", "1"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True,
                         text=True)
    try:
        # wait for the first finished run on the progress bar, then Ctrl-C
        err = []
        reader = threading.Thread(target=lambda: err.extend(iter(lambda: p.stderr.read(1), "")), daemon=True)
        reader.start()
        wait_for(lambda: re.search(r"\b[1-9]\d*/12\b", "".join(err)) or p.poll() is not None, 60,
                 "the first finished run")
        assert p.poll() is None, "".join(err)
        os.killpg(p.pid, signal.SIGINT)
        p.wait(60)
        reader.join(10)
        text = "".join(err)
        assert p.returncode == 130, text
        assert "--resume" in text
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(10)
    # nothing of the group is left running
    wait_for(lambda: not _group_alive(p.pid), 20, "the campaign's processes to end")
    assert not list((out / "runs").glob(".*.tmp"))
    done = results.read_table(out, columns=["run_index"]).column("run_index").to_pylist()
    assert 1 <= len(done) < 12 and len(set(done)) == len(done)
    # without --resume the folder is refused; with it, the missing runs are made
    r = subprocess.run([str(RA), "campaign", str(campaign_file), "--out", str(out), "--workers", "1"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "--resume" in r.stderr
    st = jobs.run_campaign(campaign_file, out, workers=1, resume=True, progress=False, summary=False,
                           log=lambda *a: None)
    assert st["skipped"] == len(done) and st["rows"] == 12 - len(done)
    assert rows(out) == rows(reference)


def _group_alive(pgid):
    try:
        os.killpg(pgid, 0)
        return True
    except ProcessLookupError:
        return False
    except PermissionError:
        return True


def test_kill_a_worker_mid_run_loses_nothing(campaign_file, reference, external_cluster, tmp_path):
    """Last in this file: it ends one of the external cluster's two workers."""
    from distributed import Client

    out = tmp_path / "killed"
    addr = external_cluster["address"]
    procs = {p.pid: p for p in external_cluster["procs"][1:]}
    driver = subprocess.Popen([str(RA), "campaign", str(campaign_file), "--out", str(out), "--scheduler", addr,
                               "--batch", "1", "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                              text=True)
    try:
        with Client(addr, timeout="20s") as c:
            pids = c.run(os.getpid)  # worker address -> pid
            assert set(pids.values()) == set(procs)

            def busy_worker():
                for w, keys in c.processing().items():
                    if any(str(k).startswith("rocketalign-") for k in keys) and w in pids:
                        return pids[w]
                return None

            pid = wait_for(busy_worker, 60, "a worker running a campaign task")
        os.kill(pid, signal.SIGKILL)  # mid-run: it holds a task in processing
        procs[pid].wait(10)
        text, _ = driver.communicate(timeout=120)
    finally:
        end(driver)
    assert driver.returncode == 0, text
    got = rows(out)
    assert sorted(got["run_index"]) == list(range(12))  # every run exactly once
    assert got == rows(reference)

"""The engine on an embedded one-worker cluster: a task that fails as a whole (outside the
per-run guard) becomes failure rows for its runs; every run is written once."""

from __future__ import annotations

from rocketalign.tools.campaign import engine, runs


class Rows:
    def __init__(self):
        self.rows, self.closed = [], False

    def add(self, rows):
        self.rows.extend(rows)

    def close(self):
        self.closed = True


def test_a_failed_task_becomes_failure_rows_and_the_others_finish():
    items = [{"run_index": i, "run_id": f"{i:016x}", "point": 0, "sample": 0, "seed": i + 1, "params": {}}
             for i in range(6)]
    w = Rows()
    with engine.dask_client(workers=1) as client:
        # no "campaign" in what the tasks share: run_sim_batch raises before its per-run guard
        counts = engine.execute(client, runs.run_sim_batch, {"code_version": ""}, iter(items), 6, 6, w,
                                lambda item, reason: {"run_index": item["run_index"], "error": reason},
                                batch_size=2, progress=False)
    assert w.closed and sorted(r["run_index"] for r in w.rows) == list(range(6))
    assert all(r["error"].startswith("task failed: KeyError") for r in w.rows)
    assert counts["task_failures"] == 3 and counts["failed"] == 6 and counts["tasks"] == 3

"""The fan-out engine's arithmetic: flights per task and the shrinking last tasks
(sim_vehicle/experiments/fanout.py); its clusters are in tests/integration/test_campaign_dask.py."""

from __future__ import annotations

import math

from sim_vehicle.experiments import fanout


def test_task_sizes_cover_every_item_once_and_end_in_single_flights():
    for n, batch, threads in ((200, 8, 2), (12, 1, 2), (1000, 8, 4), (7, 8, 2), (1, 8, 1)):
        sizes = fanout.task_sizes(n, batch, threads)
        assert sum(sizes) == n and all(1 <= s <= batch for s in sizes)
        assert sizes == sorted(sizes, reverse=True)        # full batches first, then fewer
        # no task is more than a 2·threads share of what was left when it was cut
        left = n
        for s in sizes:
            assert s <= max(1, math.ceil(left / (2 * threads)))
            left -= s
    sizes = fanout.task_sizes(200, 8, 2)
    assert sizes[:22] == [8] * 22 and sizes[-4:] == [1, 1, 1, 1]
    assert fanout.task_sizes(0, 8, 2) == []


def test_task_batch_keeps_eight_tasks_per_thread_and_caps_the_batch():
    assert fanout.task_batch(12, 2) == 1               # the integration test's campaign: one flight a task
    assert fanout.task_batch(200, 2) == 8
    assert fanout.task_batch(200, 4) == 6               # 200 // 32
    assert fanout.task_batch(10_000, 2) == fanout.MAX_FLIGHTS_PER_TASK
    assert fanout.task_batch(0, 2) == 1

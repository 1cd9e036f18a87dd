"""Fan-out: many flights on Dask distributed, one engine for `sim_vehicle sweep` and `reproduce`.

    for item, result in fan_out(func, items, workers=N | scheduler="tcp://HOST:PORT", args=(...)):

`fan_out` yields (item, func(item, *args)) as the flights finish: on the cluster at
`scheduler`, else on a LocalCluster of `workers` single-threaded worker processes, else
(one worker, no scheduler) in this process, in order. A LocalCluster's workers are forked,
ready to fly, from multiprocessing's fork server, which imports distributed and the flight's
modules beside the client's own start (`prestart_workers` starts it before anything else, so
its imports also run beside the caller's checks of its input; `workers_prestarted` does
that for a command's whole run, and stops the server at its end). Its event loops are quieted (QUIET_WORKER_CONFIG), tasks carry
several flights when there are many (`task_batch`), fewer towards the end (`task_sizes`).

This module imports nothing heavy at its top (no numpy, numba or distributed), so that a
command can start the workers' imports first thing.
"""

from __future__ import annotations

import contextlib
import hashlib
import itertools
import os
import time
from pathlib import Path

# What a flight imports when it runs (fly_row's and reproduce.fly_one's imports are lazy,
# for the client): a LocalCluster's workers import it before their first task (fan_out).
FLIGHT_MODULES = ("sim_vehicle.flights.team",)


# The local cluster's Dask settings. A flight is pure Python holding the GIL; every wake-up of
# the worker's event loop (another thread of the same process) takes the GIL from it, and on a
# loaded machine waits for a core to get it back. Measured (benchmarks/campaign_scaling.py,
# docs/results.md): the statistical profiler (a sample every 10 ms) cost ~50 % CPU per flight;
# the event-loop health tick (every 20 ms; it only feeds the "event loop unresponsive"
# warning) and the memory and system monitors (100 ms, 500 ms) took the worker from ~20 to
# ~150-350 voluntary context switches a second and ~10 % CPU beside the flights, half of it in
# the scheduler's own ticks. Slower, they still warn, limit memory and feed the dashboard.
# On a cluster of your own, the same as environment variables of `dask scheduler` and
# `dask worker`: DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED=False,
# DASK_DISTRIBUTED__ADMIN__TICK__INTERVAL=1s, DASK_DISTRIBUTED__WORKER__MEMORY__MONITOR_INTERVAL=1s,
# DASK_DISTRIBUTED__ADMIN__SYSTEM_MONITOR__INTERVAL=5s.
QUIET_WORKER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
}


# Several flights per Dask task when there are many: each task costs the scheduler, the client
# and the worker some milliseconds of CPU (~4 % of a 10 s flight's, measured with
# benchmarks/campaign_scaling.py at load 18), whatever it carries. At least 8 tasks per worker
# thread stay, so the load still balances and a lost worker loses little.
MAX_FLIGHTS_PER_TASK = 8


def task_batch(n_items: int, threads: int) -> int:
    """Items per task for `fan_out(batch=None)`: up to MAX_FLIGHTS_PER_TASK, while every
    worker thread still gets at least 8 tasks."""
    return max(1, min(MAX_FLIGHTS_PER_TASK, n_items // (8 * max(threads, 1))))


def task_sizes(n_items: int, batch: int, threads: int) -> list[int]:
    """Items of each task, in order: `batch` while many are left, then fewer, down to one
    item a task (guided self-scheduling: at most ceil(left / (2 threads)) each). Full batches
    to the end would leave the last ones' workers flying alone: with 25 tasks of 8 path-1
    flights on 2 workers one flew 104 flights, the other 96, 3.3 s idle of a 47 s run."""
    sizes, left, share = [], n_items, 2 * max(threads, 1)
    while left > 0:
        size = max(1, min(batch, -(-left // share)))
        sizes.append(size)
        left -= size
    return sizes


def _run_batch(func, batch: list, *args) -> list:
    return [func(item, *args) for item in batch]


def _forkserver(preload: list[str]) -> dict:
    """Start multiprocessing's fork server, with `preload` imported in it, for the
    LocalCluster's workers to be forked from it ready to fly; returns the Dask setting that
    makes the nanny fork them there ({} where there is no fork server).

    The server imports on another core while this process starts the scheduler and its
    dashboard, where a spawned worker would start to import only once the scheduler is up;
    and a worker exits at once, as a fork (docs/results.md, "Scale"). It starts with the
    environment the nanny gives a worker (distributed.nanny.pre-spawn-environ: one BLAS
    thread, the malloc trim), which libraries read as they load: in the server, before any
    fork. One server per process, started by the first call; it ends with this process, or
    with the block of workers_prestarted that started it.
    """
    import multiprocessing
    from multiprocessing import forkserver

    if "forkserver" not in multiprocessing.get_all_start_methods():
        return {}
    multiprocessing.get_context("forkserver").set_forkserver_preload(preload)
    # as the nanny does in this process before it starts a worker (nanny.py, WorkerProcess.start)
    os.environ.update({k: str(v) for k, v in _pre_spawn_environ().items()})
    forkserver.ensure_running()
    return {"distributed.worker.multiprocessing-method": "forkserver"}


def _pre_spawn_environ() -> dict:
    """distributed.nanny.pre-spawn-environ, the environment the nanny gives a worker, without
    importing distributed: its defaults file under this process' Dask configuration, merged as
    distributed's own import merges them (dask.config.update_defaults). Importing distributed
    first took 0.2 s that the fork server could already spend on its own imports."""
    import importlib.util

    import dask.config
    import yaml
    spec = importlib.util.find_spec("distributed")
    with open(Path(spec.origin).with_name("distributed.yaml")) as f:
        defaults = yaml.safe_load(f)
    return dask.config.get("distributed.nanny.pre-spawn-environ",
                           config=dask.config.merge(defaults, dask.config.config))


def _worker_preload(module: str, preload) -> list[str]:
    """What a LocalCluster's workers import before their first task: distributed, the module
    of the function they run (what that imports when it runs is `preload`'s to name), and last
    fork_ready, which freezes it all."""
    return ["distributed", *({module} - {"__main__"}), *preload, "sim_vehicle.experiments.fork_ready"]


def flies_in_process(workers: int, scheduler: str | None) -> bool:
    """fan_out's default: one worker and no scheduler fly in this process, without Dask."""
    return scheduler is None and workers <= 1


def starts_local_cluster(workers: int, scheduler: str | None) -> bool:
    """Whether fan_out(workers=, scheduler=) starts a LocalCluster (by its default rule)."""
    return scheduler is None and not flies_in_process(workers, scheduler)


def _forkserver_pid() -> int | None:
    """The pid of this process' fork server, None when none runs (multiprocessing keeps it
    on its one ForkServer; there is no public accessor)."""
    from multiprocessing import forkserver
    return getattr(forkserver._forkserver, "_forkserver_pid", None)


def prestart_workers(module: str, preload: tuple[str, ...] = FLIGHT_MODULES) -> bool:
    """Start, now, the fork server that the LocalCluster of fan_out(func, ..., preload=preload)
    forks its workers from (`module`: func's), so that its imports (~0.85 s) run beside the
    caller's own start: its imports, the check of its input, the scheduler. True if this call
    started the server (fan_out starts it otherwise). The caller's process takes the workers'
    environment (_forkserver), as the nanny would give it later, but before the caller has
    loaded numpy: it too runs one BLAS thread."""
    running = _forkserver_pid() is not None
    _forkserver(_worker_preload(module, preload))
    return not running


def _stop_forkserver() -> None:
    """End the fork server now (SIGTERM, then multiprocessing's own stop: closes its pipe,
    reaps it, removes its socket). Asked during its imports, it would otherwise finish them
    first (it only looks for its parent's end between forks), holding the command's stdout
    and stderr open till then."""
    import signal
    from multiprocessing import forkserver
    pid = _forkserver_pid()
    if pid is None:
        return
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGTERM)
    forkserver._forkserver._stop()


@contextlib.contextmanager
def workers_prestarted(module: str, local_cluster: bool, preload: tuple[str, ...] = FLIGHT_MODULES):
    """A command's whole run, with its LocalCluster's workers importing from its first line
    (prestart_workers, when `local_cluster`: starts_local_cluster's answer for its options),
    and their fork server stopped at its end, however it ends: a refused input, Ctrl-C, or
    a finished run whose cluster is closed. A server that was already running is left."""
    started = local_cluster and prestart_workers(module, preload)
    try:
        yield
    finally:
        if started:
            _stop_forkserver()


@contextlib.contextmanager
def _dask_client(workers: int, scheduler: str | None, preload: list[str]):
    """A Client of the cluster at `scheduler`, else of a LocalCluster of `workers`
    single-threaded processes whose workers import `preload` before their first task
    (fan_out), closed at the end with what it started."""
    import logging

    if scheduler is not None:
        from dask.distributed import Client
        with Client(scheduler) as client:
            yield client
        return
    # The fork server first: its imports (~0.9 s, the longest part of the start) then run
    # beside this process' own import of distributed and the scheduler's start.
    fork = _forkserver(preload)
    import dask
    from dask.distributed import Client, LocalCluster
    try:
        import bokeh  # noqa: F401 - the dashboard needs it
        dashboard = "127.0.0.1:0"
    except ImportError:
        dashboard = None
    # CRITICAL: a worker that loses its scheduler while the cluster shuts down logs a
    # traceback at ERROR; a lost flight reaches the client through its future instead.
    with dask.config.set({**QUIET_WORKER_CONFIG, **fork}):
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=dashboard, silence_logs=logging.CRITICAL)
    with cluster, Client(cluster) as client:
        yield client


def fan_out(func, items: list, *, workers: int = 1, scheduler: str | None = None, args: tuple = (),
            window: int | None = None, on_error=None, announce=None, in_process: bool | None = None,
            batch: int | None = 1, preload: tuple[str, ...] = ()):
    """Yield (item, func(item, *args)) as the flights finish, on Dask: the cluster at
    `scheduler`, else a LocalCluster of `workers` single-threaded processes; workers == 1
    with no scheduler: in this process, in order. At most `window` tasks are submitted at a
    time (default 4 per worker thread). A task that fails on the cluster (e.g. its worker
    was lost more often than the scheduler's allowed-failures) yields on_error(item, exc).
    `in_process=False` starts a LocalCluster even for one worker
    (benchmarks/campaign_scaling.py); `announce(text)` says which cluster, once it is up and
    before the first task. `batch`: items per task (None: task_batch's choice for the
    cluster); the items of a task come out together when it finishes, and a task that fails
    yields on_error for each. `preload`: modules a LocalCluster's workers import before their
    first task, besides func's own (what func imports when it runs)."""
    if not items:
        return
    if in_process is None:
        in_process = flies_in_process(workers, scheduler)
    if in_process:
        for item in items:
            yield item, func(item, *args)
        return
    from dask.distributed import as_completed
    with _dask_client(workers, scheduler, _worker_preload(func.__module__, preload)) as client:
        info = client.scheduler_info()
        threads = sum(w.get("nthreads", 1) for w in info.get("workers", {}).values()) or max(workers, 1)
        if announce is not None:
            link = client.dashboard_link if "dashboard" in info.get("services", {}) else None
            announce(f"dask: {client.scheduler.address}, {len(info.get('workers', {}))} worker(s)"
                     + (f"; dashboard {link}" if link else "; no dashboard"))
        window = window or max(8, 4 * threads)
        if batch is None:
            batch = task_batch(len(items), threads)
        token = hashlib.sha1(f"{os.getpid()} {time.time()}".encode()).hexdigest()[:8]
        starts = itertools.accumulate(task_sizes(len(items), batch, threads), initial=0)
        chunks = (items[a:b] for a, b in itertools.pairwise(starts))
        it = iter(enumerate(chunks))
        pending = {}
        ac = as_completed()

        def submit_next() -> bool:
            try:
                i, chunk = next(it)
            except StopIteration:
                return False
            if batch == 1:
                fut = client.submit(func, chunk[0], *args, key=f"flight-{token}-{i}", pure=False)
            else:
                fut = client.submit(_run_batch, func, chunk, *args, key=f"flights-{token}-{i}", pure=False)
            pending[fut.key] = chunk
            ac.add(fut)
            return True
        for _ in range(window):
            if not submit_next():
                break
        for fut in ac:
            chunk = pending.pop(fut.key)
            try:
                res = fut.result()
                results = [res] if batch == 1 else res
            except Exception as exc:  # noqa: BLE001 - KilledWorker and friends
                if on_error is None:
                    raise
                results = [on_error(item, exc) for item in chunk]
            fut.release()
            for item, res in zip(chunk, results):
                yield item, res
            submit_next()


def skip_exit_collection() -> None:
    """Spare this process the garbage collection Python makes as it exits (gc.freeze): in a
    Dask client it scans some 220k objects, 0.55 s of a sweep's end, 0.05 s frozen
    (docs/results.md "Scale"). For a command whose work is done and whose files are closed:
    what is then left in reference cycles is not finalised."""
    import gc
    gc.freeze()

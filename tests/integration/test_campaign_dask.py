"""`sim_vehicle sweep` on a real Dask cluster: a `dask scheduler` and `dask worker` processes
on loopback started here (free ports, no dashboard, one thread each) and stopped by pid.

* the rows flown on the cluster equal, in every column but wall_s, the rows flown with
  `--workers 1` (in one process);
* `kill -9` of a worker mid-campaign: the campaign completes with every row exactly once,
  the same rows;
* Ctrl-C half-way, then `--resume`: the same table as the uninterrupted run;
* three failing rows re-fly with their `sim_vehicle fly …` command to the same figures.
"""

from __future__ import annotations

import json
import math
import os
import shlex
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sim_vehicle.experiments.campaign import MACHINE_KEYS, flatten, read_results

# 12 short flights (4 s each, well under a second of wall time apiece on an idle core); LQR
# fails the 5 cm test with half or 40 % of the mass, so there are failing rows to re-fly.
CAMPAIGN = """
[campaign]
name = "test-small"
design = "grid"
seed = 3
batch_rows = 2
success = { rmse_after_capture_m = 0.05 }

[factors]
scenario = ["hinf-quat-path1", "lqr-path1"]
duration_s = 4.0
mass_factor = [0.4, 0.5, 1.0]
seed = [1, 2]
"""
N_ROWS = 12
SWEEP_TIMEOUT_S = 300


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _dask_cli() -> list[str]:
    return [str(Path(sys.executable).with_name("dask"))]


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=5)


def _start_worker(address: str, tmp: Path, name: str) -> subprocess.Popen:
    # --no-nanny: the worker is this very process, so kill -9 of its pid loses it
    return subprocess.Popen(_dask_cli() + ["worker", address, "--host", "127.0.0.1", "--nworkers", "1",
                                           "--nthreads", "1", "--no-dashboard", "--no-nanny", "--name", name,
                                           "--local-directory", str(tmp / name), "--death-timeout", "60"],
                            stdout=subprocess.DEVNULL, stderr=open(tmp / f"{name}.log", "w"))


def _wait_workers(address: str, n: int, timeout_s: float = 120.0) -> None:
    from dask.distributed import Client
    with Client(address, timeout=timeout_s) as c:
        c.wait_for_workers(n, timeout=timeout_s)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("dask")
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    sched = subprocess.Popen(_dask_cli() + ["scheduler", "--host", "127.0.0.1", "--port", str(port),
                                            "--no-dashboard"],
                             stdout=subprocess.DEVNULL, stderr=open(tmp / "scheduler.log", "w"))
    workers = []
    try:
        workers = [_start_worker(address, tmp, f"w{i}") for i in range(2)]
        _wait_workers(address, 2)
        yield {"address": address, "tmp": tmp, "workers": workers}
    finally:
        for w in workers:
            _stop(w)
        _stop(sched)


@pytest.fixture(scope="module")
def campaign_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("campaign") / "small.toml"
    p.write_text(CAMPAIGN)
    return p


def _sweep(campaign: Path, out: Path, *extra: str, check: bool = True) -> subprocess.CompletedProcess:
    p = subprocess.run([sys.executable, "-m", "sim_vehicle.cli", "sweep", str(campaign), "--out", str(out),
                        "--quiet", *extra], capture_output=True, text=True, timeout=SWEEP_TIMEOUT_S)
    if check:
        assert p.returncode == 0, p.stdout + p.stderr
    return p


def _rows(out: Path) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in read_results(out).to_pylist()]


def _same(a, b) -> bool:
    return a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))


def _assert_rows_equal(got: list[dict], want: list[dict]) -> None:
    assert [r["row"] for r in got] == list(range(N_ROWS))
    assert len(got) == len(want)
    for g, w in zip(got, want):
        assert set(g) == set(w), (g["row"], set(g) ^ set(w))
        bad = [k for k in w if not _same(g[k], w[k])]
        assert not bad, (w["row"], {k: (g[k], w[k]) for k in bad})


@pytest.fixture(scope="module")
def reference(tmp_path_factory, campaign_file):
    """The campaign flown in one process (--workers 1, no cluster)."""
    out = tmp_path_factory.mktemp("ref") / "out"
    _sweep(campaign_file, out, "--workers", "1")
    rows = _rows(out)
    assert len(rows) == N_ROWS
    return out, rows


def test_cluster_rows_equal_one_process_rows(cluster, campaign_file, reference, tmp_path):
    out = tmp_path / "out"
    p = _sweep(campaign_file, out, "--scheduler", cluster["address"])
    assert f"dask: {cluster['address']}, 2 worker(s)" in p.stdout
    _assert_rows_equal(_rows(out), reference[1])
    statuses = {r["status"] for r in reference[1]}
    assert statuses == {"ok", "failed"}
    assert (out / "report.md").exists() and (out / "campaign.json").exists()
    # rows came in batches of two, each its own part of the dataset
    assert len(list((out / "results.parquet").glob("part-*.parquet"))) >= N_ROWS // 2


@pytest.mark.slow
def test_a_lost_worker_loses_no_row_and_duplicates_none(cluster, campaign_file, reference, tmp_path):
    victim = _start_worker(cluster["address"], cluster["tmp"], "victim")
    try:
        _wait_workers(cluster["address"], 3)
        out = tmp_path / "out"
        proc = subprocess.Popen([sys.executable, "-m", "sim_vehicle.cli", "sweep", str(campaign_file),
                                 "--out", str(out), "--quiet", "--scheduler", cluster["address"]],
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        parts = out / "results.parquet"
        deadline = time.monotonic() + SWEEP_TIMEOUT_S
        while not (parts.exists() and any(parts.glob("part-*.parquet"))):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline
            time.sleep(0.02)
        os.kill(victim.pid, signal.SIGKILL)          # mid-campaign: flights still running
        victim.wait(timeout=10)
        done_at_kill = len(list(parts.glob("part-*.parquet"))) * 2
        stdout, stderr = proc.communicate(timeout=SWEEP_TIMEOUT_S)
        assert proc.returncode == 0, stdout + stderr
        assert done_at_kill < N_ROWS
        _assert_rows_equal(_rows(out), reference[1])
    finally:
        _stop(victim)


@pytest.mark.slow
def test_interrupted_then_resumed_equals_the_uninterrupted_run(campaign_file, reference, tmp_path):
    out = tmp_path / "out"
    proc = subprocess.Popen([sys.executable, "-m", "sim_vehicle.cli", "sweep", str(campaign_file),
                             "--out", str(out), "--quiet", "--workers", "1"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    parts = out / "results.parquet"
    deadline = time.monotonic() + SWEEP_TIMEOUT_S
    while not (parts.exists() and any(parts.glob("part-*.parquet"))):
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)                  # Ctrl-C
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stdout + stderr
    assert "Traceback" not in stderr
    partial = _rows(out)
    assert 0 < len(partial) < N_ROWS
    again = _sweep(campaign_file, out, "--workers", "1", check=False)
    assert again.returncode == 2 and "--resume" in again.stderr      # never silently appended
    p = _sweep(campaign_file, out, "--workers", "1", "--resume")
    assert f"{len(partial)} already there" in p.stdout
    _assert_rows_equal(_rows(out), reference[1])


def test_the_report_says_what_the_success_test_measured_at_each_factor_value(reference):
    # beside the success rate per law and value, the median / max of the tested figure: how far
    # inside or past its limit the law is there (here LQR at 40 % of the mass: far past)
    import statistics

    from sim_vehicle.experiments.campaign_report import _fmt
    out, rows = reference
    report = (out / "report.md").read_text()
    head = "`worst_rmse_after_capture_m` (the test: rmse_after_capture_m 0.05)"
    assert head in report
    table = report.split(head, 1)[1].split("\n\n", 2)[1].splitlines()
    assert table[0] == "| law | 0.4 | 0.5 | 1 |"
    for law in ("hinf-quat-path1", "lqr-path1"):
        cells = []
        for mass in (0.4, 0.5, 1.0):
            v = [r["worst_rmse_after_capture_m"] for r in rows if r["scenario"] == law and r["mass_factor"] == mass]
            cells.append(f"{_fmt(statistics.median(v))} / {_fmt(max(v))}")
        assert f"| {law} | " + " | ".join(cells) + " |" in table
    lqr_light = [r["worst_rmse_after_capture_m"] for r in rows if r["scenario"] == "lqr-path1" and r["mass_factor"] == 0.4]
    assert min(lqr_light) > 0.05


def test_three_failing_rows_re_fly_with_their_command(reference):
    out, rows = reference
    failing = [r for r in rows if r["status"] != "ok"][:3]
    assert len(failing) == 3
    report = (out / "report.md").read_text()
    for r in failing:
        assert f"`{r['command']}`" in report
        words = shlex.split(r["command"])
        assert words[:2] == ["sim_vehicle", "fly"] and words[-2:] == ["--json", "-"]
        p = subprocess.run([sys.executable, "-m", "sim_vehicle.cli", *words[1:]], capture_output=True,
                           text=True, timeout=300)
        assert p.returncode == 0, p.stderr
        flat = {k: v for k, v in flatten(json.loads(p.stdout)).items() if k not in MACHINE_KEYS}
        assert flat, "no numbers in the results JSON"
        bad = {k: (v, r.get(k)) for k, v in flat.items() if not _same(v, r.get(k))}
        assert not bad, (r["row"], bad)


FORKED_PROBE = """
import gc, json, os, sys
from sim_vehicle.experiments.fanout import fan_out

def probe(_item):
    # the worker's parent is the fork server; what it was started with
    server_env = dict(kv.split("=", 1) for kv in
                      open(f"/proc/{os.getppid()}/environ").read().split("\\0") if "=" in kv)
    return {"ppid": os.getppid(), "preloaded": "colorsys" in sys.modules,
            "server_blas": server_env.get("OPENBLAS_NUM_THREADS"),
            "server_trim": server_env.get("MALLOC_TRIM_THRESHOLD_"),
            "frozen": gc.get_freeze_count()}

if __name__ == "__main__":
    [(_, got)] = fan_out(probe, [0], workers=1, in_process=False, preload=("colorsys",))
    print(json.dumps({**got, "client": os.getpid()}))
"""


def test_a_local_clusters_workers_are_forked_from_the_fork_server_ready(tmp_path):
    # fanout._forkserver: not spawned by this process' nanny, but forked from the server
    # that imported the preload while the scheduler started, in the nanny's environment, and
    # froze it (sim_vehicle/experiments/fork_ready.py). A
    # fresh process: the server is one per process, started by its first fan_out.
    script = tmp_path / "probe.py"
    script.write_text(FORKED_PROBE)
    env = {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "MALLOC_TRIM_THRESHOLD_")}
    p = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120, env=env)
    assert p.returncode == 0, p.stderr
    got = json.loads(p.stdout.strip().splitlines()[-1])
    assert got["ppid"] != got["client"]
    assert got["preloaded"]
    assert (got["server_blas"], got["server_trim"]) == ("1", "65536")
    # fork_ready, imported last, froze what the server imported: the worker inherits it frozen
    assert got["frozen"] > 10_000


def test_fan_out_in_batches_yields_every_item_once_with_its_result():
    # a LocalCluster, several items per task (the last task short); defined here so that
    # the workers get it by value
    from sim_vehicle.experiments.fanout import fan_out

    def square_or_fail(x, offset):
        if x == 13:
            raise RuntimeError("thirteen")
        return x * x + offset
    items = list(range(20))
    got = dict(fan_out(square_or_fail, [i for i in items if i != 13], workers=2, args=(1,),
                       in_process=False, batch=3))
    assert got == {i: i * i + 1 for i in items if i != 13}
    # a task that fails (as a lost worker's does) yields on_error for each of its items
    out = list(fan_out(square_or_fail, items, workers=1, args=(0,), in_process=False, batch=4,
                       on_error=lambda item, exc: ("error", item, str(exc))))
    assert sorted(i for i, _ in out) == items
    failed = {i: r for i, r in out if isinstance(r, tuple)}
    assert failed == {i: ("error", i, "thirteen") for i in (12, 13, 14, 15)}
    assert all(r == i * i for i, r in out if i not in failed)


PRE_SPAWN_PROBE = """
import json, sys
import dask
from sim_vehicle.experiments import fanout
plain = fanout._pre_spawn_environ()
with dask.config.set({"distributed.nanny.pre-spawn-environ.OMP_NUM_THREADS": 3}):
    overridden = fanout._pre_spawn_environ()
imported_before = "distributed" in sys.modules
import distributed
print(json.dumps({"plain": plain, "overridden": overridden, "imported_before": imported_before,
                  "distributed": dask.config.get("distributed.nanny.pre-spawn-environ")}))
"""


def test_the_nannys_environment_is_read_without_importing_distributed():
    # fanout._pre_spawn_environ: what distributed's import would make of the setting, the
    # user's Dask configuration over distributed's defaults, with distributed not imported
    p = subprocess.run([sys.executable, "-c", PRE_SPAWN_PROBE], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    got = json.loads(p.stdout.strip().splitlines()[-1])
    assert not got["imported_before"]
    assert got["plain"] == got["distributed"] and got["plain"]["MALLOC_TRIM_THRESHOLD_"] == 65536
    assert got["overridden"] == {**got["plain"], "OMP_NUM_THREADS": 3}


REFUSED_PROBE = """
import json, sys
from multiprocessing import forkserver
import psutil
from sim_vehicle import cli
from sim_vehicle.experiments import fanout
started, prestart = [], fanout.prestart_workers
fanout.prestart_workers = lambda *a, **k: started.append(prestart(*a, **k)) or started[-1]
rc = cli.main(["sweep", sys.argv[1], "--out", sys.argv[2], "--workers", "2"])
print(json.dumps({"rc": rc, "started": started, "server": forkserver._forkserver._forkserver_pid,
                  "servers": [c.pid for c in psutil.Process().children() if "forkserver" in " ".join(c.cmdline())]}))
"""


def test_a_refused_campaign_stops_the_workers_it_had_started(tmp_path):
    # sweep with a LocalCluster starts its workers' fork server before it reads the file
    # (fanout.prestart_workers); a refused file ends it at once, and leaves nothing behind
    bad = tmp_path / "bad.toml"
    bad.write_text('[campaign]\nname = "t"\n[factors]\nscenario = ["hinf-quat-path1"]\nmass_factor = [0.0]\n')
    p = subprocess.run([sys.executable, "-c", REFUSED_PROBE, str(bad), str(tmp_path / "out")],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    got = json.loads(p.stdout.strip().splitlines()[-1])
    assert got["rc"] == 2 and "factors.mass_factor[0]: must be > 0" in p.stderr
    assert got["started"] == [True]
    assert got["server"] is None and got["servers"] == []
    assert not (tmp_path / "out").exists()

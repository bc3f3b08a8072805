"""`v2imap batch` against real process failures: a worker killed in the middle of a unit
(retried once, reported after a second loss), and Ctrl-C of the command line (its own local
cluster) followed by a rerun that keeps the finished units."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import dask
import pytest

from v2imap.batch import BatchConfig, run_batch
from v2imap.jobs.simulate import simulate
from v2imap.sim.config import RecordingConfig, ScenarioConfig, SensorsConfig, SimulateConfig

PLAN = """\
recordings:
  north:
    drives: recordings/*/recording
chain:
  - name: map
    command: build-map
    per: group
    recordings: drives
    topic: /roadside/lidar/points
  - name: loc
    command: localize
    recordings: drives
    inputs: {mapdir: "@map"}
    options: {topic: /vehicle/lidar/points}
  - name: roadside
    command: detect
    recordings: drives
    inputs: {map_dir: "@map"}
    options: {topic: /roadside/lidar/points}
    chunk_frames: 1
"""


@pytest.fixture(scope="module")
def plan(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("batch_processes")
    simulate(SimulateConfig(ScenarioConfig(seed=2, frames=4), SensorsConfig(camera_every=0),
                            RecordingConfig(format="ros2", previews=False)), root / "recordings" / "seed2")
    (root / "plan.yaml").write_text(PLAN)
    return root / "plan.yaml"


def _rows(out: Path) -> dict[str, dict]:
    with open(out / "batch.csv", newline="") as f:
        return {r["unit"]: r for r in csv.DictReader(f)}


def _kill_while_running(client, unit: str, times: int, deadline: float) -> list[int]:
    """SIGKILL the worker process running ``unit``, ``times`` times (each after the task is
    running again on the restarted worker)."""
    killed: list[int] = []
    while len(killed) < times and time.monotonic() < deadline:
        for addr, keys in client.processing().items():
            if any(str(k).startswith(f"{unit}-") for k in keys):
                try:
                    pid = client.run(os.getpid, workers=[addr]).get(addr)
                except OSError:  # that worker is gone already; the scheduler has not yet seen it
                    continue
                if pid is not None and pid not in killed:
                    os.kill(pid, signal.SIGKILL)
                    killed.append(pid)
        time.sleep(0.005)
    return killed


def test_a_lost_worker_is_retried_once_then_reported(plan):
    from dask.distributed import Client

    from v2imap.batch.runner import local_cluster

    out = plan.parent / "out_killed"
    with local_cluster(BatchConfig(workers=1, dashboard_address=":0")) as cluster, Client(cluster) as client:
        box: dict = {}
        config = BatchConfig(plan=str(plan), output=str(out), scheduler=cluster.scheduler_address)
        runner = threading.Thread(target=lambda: box.update(result=run_batch(config)))
        runner.start()
        # the unit's worker killed while it runs, then again while its retry runs on the
        # restarted worker; a pid asked of the killed worker fails within a second instead of
        # dask's 30 s connect timeout, so the retry is not missed while the scheduler waits
        with dask.config.set({"distributed.comm.timeouts.connect": "1s"}):
            killed = _kill_while_running(client, "map/north", 2, time.monotonic() + 60)
        runner.join(120)
    assert len(killed) == 2 and "result" in box
    rows = {r["unit"]: r for r in box["result"].rows}
    assert rows["map/north"]["status"] == "failed"
    assert rows["map/north"]["error"].startswith("worker lost, retried once")
    assert rows["loc/north/seed2"]["status"] == "skipped"
    assert "map/north (failed)" in rows["loc/north/seed2"]["error"]
    assert _rows(out)["map/north"]["status"] == "failed"


def _cli(*args: str, **kw) -> subprocess.Popen:
    return subprocess.Popen([str(Path(sys.executable).parent / "v2imap"), *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True, **kw)


def test_ctrl_c_keeps_finished_units_and_a_rerun_continues(plan):
    out = plan.parent / "out_ctrl_c"
    args = ("batch", str(plan), "-o", str(out), "--workers", "1", "--dashboard-address", ":0")
    proc = _cli(*args)
    deadline = time.monotonic() + 90
    finished = out / "units" / "map" / "north" / "summary.json"
    while time.monotonic() < deadline and proc.poll() is None:
        if finished.is_file() and "batch" in json.loads(finished.read_text() or "{}"):
            break
        time.sleep(0.02)
    assert proc.poll() is None, proc.communicate()
    os.killpg(proc.pid, signal.SIGINT)              # as a terminal's Ctrl-C: the whole group
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, (stdout, stderr)
    assert "Traceback" not in stdout + stderr
    said = [line for line in (stdout + stderr).splitlines() if line.startswith("interrupted")]
    assert said == [f"interrupted: finished units are kept in {out}; run the same command again "
                    "to continue"]
    rows = _rows(out)
    assert rows["map/north"]["status"] == "done"
    assert "interrupted" in {r["status"] for r in rows.values()}

    rerun = _cli(*args)
    stdout, stderr = rerun.communicate(timeout=120)
    assert rerun.returncode == 0, (stdout, stderr)
    assert "dashboard: http" in stderr
    rows = _rows(out)
    assert rows["map/north"]["status"] == "up-to-date"
    assert {r["status"] for u, r in rows.items() if u != "map/north"} <= {"done", "up-to-date"}
    assert json.loads((out / "summary.json").read_text())["counts"]["failed"] == 0

"""The Ray engine on real clusters: loopback only, several nodes, nodes and daemons killed.

Slow: every test starts Ray (about 10 s of a shared machine each).  The
clusters are Ray's own test clusters (``ray.cluster_utils.Cluster``: several
raylets on this machine, one CPU each, on ``127.0.0.1``).
"""

import contextlib
import ipaddress
import json
import os
import signal
import subprocess
import sys
import threading
import time

import pandas as pd
import psutil  # a dev dependency (pyproject.toml): the process checks below
import pytest

from sbw_eval.batch.engine import descendants, run_batch
from sbw_eval.batch.outcome import EXIT_CLUSTER_LOST
from sbw_eval.batch.ray_engine import (
    LOOPBACK,
    _comm,
    _loopback_node_address,
    start_local_cluster,
    system_processes,
)
from sbw_eval.studies.reliability import history_hashes, same_results
from tests.support import SMOKE_SWEEP as SMOKE
from tests.support import SUBPROCESS_ENV as ENV
from tests.support import process_alive as _alive

ray = pytest.importorskip("ray")

pytestmark = [pytest.mark.slow, pytest.mark.skipif(not sys.platform.startswith("linux"),
                                                   reason="/proc")]  # fmt: skip


def _road_sweep(folder):
    """The smoke sweep's four own-road runs (same run ids), for the slower fault tests."""
    sweep = folder / "road.toml"
    sweep.write_text(
        SMOKE.read_text()
        .replace(', "../catalogue/highway_surface.toml"', "")
        .replace('"../catalogue/', f'"{SMOKE.parent.parent}/catalogue/')
    )
    return sweep


def _same_as_local(local, out):
    """Tables and history hashes of ``out`` equal the local smoke's rows of the same runs."""
    ids = list(pd.read_parquet(out / "episodes.parquet")["run_id"])
    assert ids
    for name in ("episodes.parquet", "segments.parquet"):
        mine = pd.read_parquet(out / name)
        want = pd.read_parquet(local / name)
        want = want[want["run_id"].isin(ids)].reset_index(drop=True)
        pd.testing.assert_frame_equal(mine, want)
    theirs = history_hashes(local)
    assert history_hashes(out) == {i: theirs[i] for i in ids}


@pytest.fixture
def two_nodes():
    """A head and a worker node on loopback, one CPU each; the worker node is returned too."""
    from ray.cluster_utils import Cluster

    with _loopback_node_address():  # for the whole test: Ray reads it at every node lookup
        cluster = Cluster(
            initialize_head=True,
            head_node_args={"node_ip_address": LOOPBACK, "num_cpus": 1, "include_dashboard": False},
        )
        worker = cluster.add_node(node_ip_address=LOOPBACK, num_cpus=1)
        try:
            yield cluster, worker
        finally:
            if ray.is_initialized():
                ray.shutdown()
            cluster.shutdown()


def _address(cluster):
    """The head's GCS on loopback (``cluster.address`` names the machine's outward address)."""
    return f"{LOOPBACK}:{cluster.address.rpartition(':')[2]}"


def _records(out):
    runs = out / "runs"
    return len(list(runs.glob("*.json"))) if runs.is_dir() else 0


def _wait_for_records(out, count, timeout_s=120.0, proc=None):
    deadline = time.monotonic() + timeout_s
    while _records(out) < count:
        assert time.monotonic() < deadline, "the batch made no progress"
        assert proc is None or proc.poll() is None, proc.stderr.read().decode()
        time.sleep(0.05)


def _none_alive_within(pids, limit_s=10.0):
    deadline = time.monotonic() + limit_s
    while any(_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    return [p for p in pids if _alive(p)]


def _is_loopback(host):
    return ipaddress.ip_address(host.removeprefix("::ffff:")).is_loopback


def test_the_engines_own_cluster_listens_on_loopback_only():
    start_local_cluster()
    try:

        @ray.remote
        def pid():
            return os.getpid()

        worker = ray.get(pid.remote())
        family = [os.getpid(), *descendants(os.getpid())]
        assert worker in family
        listening = []
        for p in family:
            try:
                conns = psutil.Process(p).net_connections(kind="inet")
            except psutil.Error:
                continue
            listening += [(p, c.laddr.ip) for c in conns if c.status == psutil.CONN_LISTEN]
        owners = {p for p, _ in listening}
        assert os.getpid() in owners and worker in owners  # the batch's and a worker's server
        assert {"gcs_server", "raylet"} <= set(system_processes().values())
        assert listening and all(_is_loopback(ip) for _, ip in listening), listening
        assert ray.get_runtime_context().gcs_address.startswith(f"{LOOPBACK}:")
    finally:
        ray.shutdown()


def test_a_two_node_cluster_gives_the_local_engines_tables(smoke_one_worker, two_nodes, tmp_path):
    cluster, _ = two_nodes
    out = tmp_path / "two_nodes"
    summary = run_batch(SMOKE, out, engine="ray", ray_address=_address(cluster))
    assert summary.failed == 0 and summary.ran == summary.total
    assert same_results(smoke_one_worker, out)
    book = pd.read_csv(out / "runs.csv")
    assert (book["attempts"] == 1).all() and (book["reruns_after_crash"] == 0).all()


def test_a_node_killed_mid_sweep_has_its_runs_rescheduled(smoke_one_worker, two_nodes, tmp_path):
    cluster, worker = two_nodes
    out = tmp_path / "node_killed"
    raylet = worker.all_processes[ray._private.ray_constants.PROCESS_TYPE_RAYLET][0].process
    killed = threading.Event()

    def kill_when_started():
        _wait_for_records(out, 1)
        deadline = time.monotonic() + 60.0
        while not any(  # a run in flight on that node: its worker is titled after the task
            _comm(p).startswith("ray::execute") for p in descendants(raylet.pid)
        ):
            if time.monotonic() > deadline:
                return
            time.sleep(0.02)
        workers = descendants(raylet.pid)
        os.kill(raylet.pid, signal.SIGKILL)
        # the machine is gone: its workers with it (one left alone finished its run and
        # returned the result before it noticed its raylet was dead)
        for pid in workers:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        killed.set()

    killer = threading.Thread(target=kill_when_started, daemon=True)
    killer.start()
    summary = run_batch(SMOKE, out, engine="ray", ray_address=_address(cluster))
    killer.join(timeout=5.0)
    assert killed.is_set() and summary.failed == 0
    assert same_results(smoke_one_worker, out)
    book = pd.read_csv(out / "runs.csv")
    assert (book["attempts"] == 1).all()  # the runs of the dead node were not charged
    assert book["reruns_after_crash"].sum() >= 1  # but rerun, on the node that is left
    cluster.remove_node(worker, allow_graceful=False)


def _cli_ray_batch(sweep, out, *extra):
    # a batch attached to a loopback test cluster must take 127.0.0.1 as its own node's
    # address too (Ray's setting for one-machine clusters; see ray_engine's docstring)
    env = {**ENV, "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"} if extra else ENV
    return subprocess.Popen(
        [sys.executable, "-m", "sbw_eval.cli", "batch", str(sweep), "--out", str(out),
         "--engine", "ray", "--json", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env,
    )  # fmt: skip


def _family_until_exit(proc, seen):
    """Collect every descendant of ``proc`` until it exits; its exit status."""
    while proc.poll() is None:
        seen.update(descendants(proc.pid))
        time.sleep(0.2)
    return proc.returncode


@pytest.mark.parametrize("daemon", ["raylet", "gcs_server"])
def test_a_daemon_of_the_engines_own_cluster_killed_restarts_it(smoke_one_worker, tmp_path, daemon):
    out = tmp_path / f"{daemon}_killed"
    proc = _cli_ray_batch(_road_sweep(tmp_path), out)
    _wait_for_records(out, 1, timeout_s=180.0, proc=proc)
    seen = set(descendants(proc.pid))
    victims = [pid for pid, name in system_processes(proc.pid).items() if name == daemon]
    assert victims
    os.kill(victims[0], signal.SIGKILL)
    rc = _family_until_exit(proc, seen)
    stdout, stderr = proc.communicate()
    assert rc == 0, stderr.decode()[-2000:]
    assert json.loads(stdout)["failed"] == 0  # stdout is the JSON object alone
    _same_as_local(smoke_one_worker, out)
    assert pd.read_csv(out / "runs.csv")["attempts"].max() == 1
    assert _none_alive_within(seen) == []  # no process of either cluster outlives the batch


def test_a_lost_cluster_stops_the_batch_in_one_line_and_a_rerun_resumes(
    smoke_one_worker, two_nodes, tmp_path
):
    cluster, worker = two_nodes
    out = tmp_path / "lost"
    sweep = _road_sweep(tmp_path)
    address = _address(cluster)
    proc = _cli_ray_batch(sweep, out, "--ray-address", address)
    _wait_for_records(out, 1, timeout_s=120.0, proc=proc)
    cluster.remove_node(worker, allow_graceful=False)
    cluster.remove_node(cluster.head_node, allow_graceful=False)
    _, stderr = proc.communicate(timeout=120)
    lines = [line for line in stderr.decode().splitlines() if line.startswith("interrupted")]
    assert proc.returncode == EXIT_CLUSTER_LOST
    assert len(lines) == 1 and "Traceback" not in stderr.decode()
    assert f"Ray cluster at {address} was lost" in lines[0]
    assert "runs done; run the same command again to resume" in lines[0]
    assert not (out / "episodes.parquet").exists()
    summary = run_batch(sweep, out, workers=2)  # resumed, here on the local engine
    assert summary.skipped >= 1
    _same_as_local(smoke_one_worker, out)

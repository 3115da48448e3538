"""The batch on a real local two-node Ray cluster (``ray start --head`` + a second ``ray start
--address``): the same summary, bit for bit, as in-process local Ray."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from test_dataset import small_demo

ROOT = Path(__file__).resolve().parents[1]
RAY = Path(sys.executable).with_name("ray")


def _free_ports(n: int) -> list[int]:
    socks = [socket.socket() for _ in range(n)]
    for s in socks:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in socks]
    for s in socks:
        s.close()
    return ports


def _node_ports() -> list[str]:
    a, b, c, d, e, f = _free_ports(6)
    return [f"--node-manager-port={a}", f"--object-manager-port={b}", f"--dashboard-agent-listen-port={c}",
            f"--dashboard-agent-grpc-port={d}", f"--runtime-env-agent-port={e}", f"--metrics-export-port={f}"]


@pytest.fixture
def cluster(tmp_path):
    """A head and a worker node, 1 CPU each, in a temporary --temp-dir; stopped with 'ray stop' after."""
    if not RAY.exists():
        pytest.skip(f"no ray command next to {sys.executable}")
    temp = Path("/tmp") / f"ray-h4-{os.getpid()}"           # short: Ray's socket paths must stay < 108 bytes
    env = {**os.environ, "PYTHONPATH": str(ROOT), "MUJOCO_GL": "egl", "RAY_USAGE_STATS_ENABLED": "0"}
    (port,) = _free_ports(1)
    address = f"127.0.0.1:{port}"
    common = ["--num-cpus=1", "--disable-usage-stats", "--node-ip-address=127.0.0.1"]
    try:
        subprocess.run([str(RAY), "start", "--head", f"--port={port}", "--include-dashboard=false",
                        f"--temp-dir={temp}", *common, *_node_ports()], env=env, check=True, capture_output=True,
                       timeout=180)
        subprocess.run([str(RAY), "start", f"--address={address}", *common, *_node_ports()], env=env, check=True,
                       capture_output=True, timeout=180)
        yield address
    finally:
        subprocess.run([str(RAY), "stop", "--force"], env=env, capture_output=True, timeout=120)
        shutil.rmtree(temp, ignore_errors=True)


@pytest.mark.slow
def test_cluster_summary_is_bit_for_bit_the_local_one(cluster, tmp_path):
    import ray

    from studio.dataset.runner import run_batch

    ds = tmp_path / "ds"
    ds.mkdir()
    for i in range(3):
        shutil.copytree(small_demo("pick_place", i), ds / f"pick-{i}")
    (ds / "broken").mkdir()
    (ds / "broken" / "meta.json").write_text("{not json")
    local = run_batch(ds, tmp_path / "local", workers=2)
    assert not ray.is_initialized()
    ray.init(address=cluster)
    try:
        nodes = [n for n in ray.nodes() if n["Alive"]]
        assert len(nodes) == 2 and ray.cluster_resources()["CPU"] == 2
    finally:
        ray.shutdown()
    remote = run_batch(ds, tmp_path / "cluster", address=cluster)
    assert remote.run["jobs"] == 3 and remote.run["address"] == cluster
    a = (tmp_path / "local" / "summary.json").read_bytes()
    b = (tmp_path / "cluster" / "summary.json").read_bytes()
    assert a == b
    assert (tmp_path / "local" / "summary.csv").read_bytes() == (tmp_path / "cluster" / "summary.csv").read_bytes()
    runs = json.loads((tmp_path / "cluster" / "run.json").read_text())["demos"]
    assert len({r["node"] for r in runs.values() if r.get("node")}) == 2      # both nodes did work
    assert local.summary["counts"]["demos"] == 4 and local.summary["counts"]["errors"] == 1

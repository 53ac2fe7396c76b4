"""A suite on a two-node local Ray cluster through ``ray_address`` (``--ray-address``): the same
records as the inline backend, and tasks ran on both nodes (issue 31 item 3).

The cluster is :class:`ray.cluster_utils.Cluster`: a head node with 1 CPU and a second node with
1 CPU, each its own raylet on this machine, so two tasks at once (``workers=2``, one CPU each)
must run on different nodes. Real PAD-v0, the smoke suite, closed-reactive, two agents: 4
episodes and 2 expert logs, recorded by the cluster's workers (each run has its own cache).
"""

from __future__ import annotations

import time

import pytest

from pad_sim.bench.records import sorted_records
from pad_sim.bench.runner import run_benchmark
from pad_sim.bench.suite import load_suite

ray = pytest.importorskip("ray")
cluster_utils = pytest.importorskip("ray.cluster_utils")

pytestmark = pytest.mark.slow

RUN = dict(agents=["constant-velocity", "expert"], modes=["closed-reactive"],
           suite=load_suite("smoke"), progress=False, log=lambda s: None)
ASIDE = ("timing", "provenance")  # wall clock, and the code state (the same process here)


@pytest.fixture(scope="module")
def cluster_run(tmp_path_factory):
    """(inline records, ray records, ids of the cluster's nodes, the ray driver still connected
    to the cluster); the finaliser disconnects and shuts the cluster down."""
    tmp = tmp_path_factory.mktemp("ray-cluster")
    inline = run_benchmark(out=tmp / "inline", backend="inline", cache=tmp / "cache-inline",
                           **RUN)
    if ray.is_initialized():  # another test's driver: run_tasks would reuse it
        ray.shutdown()
    cluster = cluster_utils.Cluster(initialize_head=True, connect=False,
                                    head_node_args={"num_cpus": 1})
    try:
        cluster.add_node(num_cpus=1)
        cluster.wait_for_nodes()
        on_ray = run_benchmark(out=tmp / "ray", backend="ray", workers=2,
                               ray_address=cluster.address, cache=tmp / "cache-ray", **RUN)
        nodes = {n["NodeID"] for n in ray.nodes() if n["Alive"]}
        yield inline, on_ray, nodes
    finally:
        ray.shutdown()
        cluster.shutdown()


def test_two_node_cluster_gives_the_inline_records(cluster_run):
    inline, on_ray, nodes = cluster_run
    assert len(nodes) == 2
    assert len(inline) == 4 and all(r["status"] == "ok" for r in inline), inline
    assert [r["key"] for r in sorted_records(inline)] == \
        [r["key"] for r in sorted_records(on_ray)]
    for a, b in zip(sorted_records(inline), sorted_records(on_ray), strict=True):
        for field in ("metrics", "stats", "status", "timeline"):
            assert a[field] == b[field], (a["key"], field)
        assert {k: v for k, v in a.items() if k not in ASIDE} == \
            {k: v for k, v in b.items() if k not in ASIDE}, a["key"]


def test_both_nodes_ran_tasks(cluster_run):
    """Ray's state API (served by the head's dashboard: ``ray[default]``) names the node of
    every task; the 2 expert logs and 4 episodes ran on both nodes."""
    _, _, nodes = cluster_run
    try:
        from ray.util.state import list_tasks

        list_tasks(limit=1)
    except Exception as e:  # noqa: BLE001 - Ray core without the dashboard: no state API
        pytest.skip(f"Ray's state API is not available here: {type(e).__name__}: {e}")
    deadline = time.monotonic() + 30  # task events reach the state API a little late
    while True:
        tasks = list_tasks(filters=[("name", "=", "_ray_call")], limit=1000)
        if len(tasks) >= 6 or time.monotonic() > deadline:
            break
        time.sleep(0.5)
    ran_on = [t.node_id for t in tasks]
    assert len(ran_on) == 6, ran_on
    assert set(ran_on) == nodes

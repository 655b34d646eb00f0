"""``workers.backend: ray``: the same records bit for bit as the process pool, on a local
two-node Ray cluster (``ray.cluster_utils.Cluster``), with a small real job: fixed-horizon
evaluations of stored test episodes, recordings included."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from ahmpc.config import SYSTEMS
from ahmpc.rollout.episode_sets import draw_test_set
from ahmpc.runtime.pool import run_pool
from ahmpc.stages import evaluate_fixed_horizons as evaluate_stage
from ahmpc.tools.compare import compare_frames

ray = pytest.importorskip("ray")
from ray.cluster_utils import Cluster  # noqa: E402

SRC = Path(__file__).resolve().parents[1] / "src"


def _on_node(*job):
    """The evaluation job and the Ray node it ran on."""
    return ray.get_runtime_context().get_node_id(), evaluate_stage._job(*job)


def _start_cluster(attempts: int = 3) -> Cluster:
    """Head and one more node, one CPU each. Ray gives a node's agents a fixed 15 s to start
    (ray-project/ray#65983, "Timed out waiting for file ... metrics_agent_port"), which a
    heavily shared 2-core machine can exceed: a failed start is retried."""
    for attempt in range(attempts):
        c = Cluster()
        try:
            c.add_node(num_cpus=1, include_dashboard=False)
            c.add_node(num_cpus=1)
            c.wait_for_nodes()
            return c
        except Exception:
            c.shutdown()
            if attempt == attempts - 1:
                raise
    raise AssertionError("unreachable")


@pytest.fixture(scope="module")
def cluster():
    # the nodes' workers import ahmpc from this checkout, as an installed package would be
    path = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = os.pathsep.join([str(SRC), path]) if path else str(SRC)
    c = _start_cluster()
    ray.init(address=c.address, include_dashboard=False, configure_logging=False, log_to_driver=False)
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # _on_node travels by value
    yield c
    ray.shutdown()
    c.shutdown()
    if path is None:
        os.environ.pop("PYTHONPATH")
    else:
        os.environ["PYTHONPATH"] = path


def test_ray_cluster_gives_the_process_pools_records(cfg, cluster):
    assert len([n for n in ray.nodes() if n["Alive"]]) == 2
    episodes = {s: draw_test_set(cfg, s)[:1] for s in SYSTEMS}
    jobs = [(cfg, s, N, -1, "test", episodes[s], True, {}) for s in SYSTEMS for N in (3, 6)]  # -1: no VF
    by_process = run_pool(evaluate_stage._job, jobs, 2, "process")
    nodes, by_ray = zip(*run_pool(_on_node, jobs, 2, "ray", backend="ray"))
    assert len(by_ray) == len(jobs)
    assert len(set(nodes)) == 2  # one CPU per node, four jobs: both nodes worked
    for ((steps_p, eps_p), files_p), ((steps_r, eps_r), files_r) in zip(by_process, by_ray):
        assert compare_frames(steps_p, steps_r) is None  # every column but the measured times
        assert compare_frames(eps_p, eps_r) is None
        assert sorted(files_p) == sorted(files_r) and files_p  # the same recordings came back


SLEEPERS = textwrap.dedent("""
    import os, sys, time
    from pathlib import Path
    from ahmpc.runtime.cli import cli
    from ahmpc.runtime.pool import run_pool

    def job(i, folder):
        Path(folder, f"{i}.pid").write_text(str(os.getpid()))
        time.sleep(300)

    if __name__ == "__main__":
        cli(lambda: run_pool(job, [(i, sys.argv[1]) for i in range(6)], 2, "sleep", backend="ray"))
""")


def test_sigterm_cancels_the_ray_tasks(cluster, tmp_path):
    """A stage on the cluster (``RAY_ADDRESS``) stopped by SIGTERM: exit 143 within seconds,
    its running tasks killed, its queued ones never started."""
    script = tmp_path / "sleepers.py"
    script.write_text(SLEEPERS)
    env = {**os.environ, "RAY_ADDRESS": cluster.address}
    proc = subprocess.Popen([sys.executable, str(script), str(tmp_path)], env=env, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while len(list(tmp_path.glob("*.pid"))) < 2:  # two CPUs in the cluster: two tasks run
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the tasks never started"
        time.sleep(0.2)
    tasks = [int(p.read_text()) for p in tmp_path.glob("*.pid")]
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "interrupted (SIGTERM)" in err and "Traceback" not in err
    deadline = time.monotonic() + 30
    while any(_alive(pid) for pid in tasks):
        assert time.monotonic() < deadline, "cancelled Ray tasks kept running"
        time.sleep(0.2)
    time.sleep(2)
    assert len(list(tmp_path.glob("*.pid"))) == 2, "queued tasks started after the interrupt"


def _alive(pid: int) -> bool:
    import psutil

    return psutil.pid_exists(pid) and psutil.Process(pid).status() != psutil.STATUS_ZOMBIE

"""The Ray backend against a real local Ray cluster (a head node started by ``ray start --head``), not a mock."""

import json
import os
import pathlib
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
from typer.testing import CliRunner

# A throw-away cluster on 127.0.0.1 without Ray's token authentication (Ray reads this when it is imported, so it
# is set before the import, for this test process and the head node alike).
os.environ["RAY_AUTH_MODE"] = "disabled"
ray = pytest.importorskip("ray")

from irl_gym import demos  # noqa: E402
from irl_gym.cli import app  # noqa: E402
from irl_gym.parallel import current_backend, parallel_map, set_backend  # noqa: E402
from irl_gym.recording import record_demos  # noqa: E402
from irl_gym.trajectory.learn import LearnConfig, learn  # noqa: E402

runner = CliRunner()
ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the cluster's workers cannot import this test file


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def cluster():
    """A head node with 2 CPUs on this machine, reached by its address like any remote cluster."""
    ray_bin = shutil.which("ray") or str(pathlib.Path(sys.executable).with_name("ray"))
    env = dict(os.environ, RAY_AUTH_MODE="disabled")
    port = _free_port()
    subprocess.run([ray_bin, "start", "--head", "--num-cpus", "2", "--port", str(port), "--node-ip-address", "127.0.0.1",
                    "--include-dashboard=false", "--disable-usage-stats"], check=True, env=env, capture_output=True)
    address = f"127.0.0.1:{port}"
    try:
        yield address
    finally:
        ray.shutdown()
        set_backend(None)
        subprocess.run([ray_bin, "stop", "--force"], env=env, capture_output=True)


def _square(x):
    return x * x, os.getpid()


def _fails_on_three(x):
    if x == 3:
        raise ValueError("three is refused")
    return x


def test_parallel_map_on_the_cluster_keeps_order_and_raises_the_workers_error(cluster):
    out = parallel_map(_square, range(12), workers=2, backend="ray", address=cluster)
    assert [v for v, _ in out] == [x * x for x in range(12)]
    assert os.getpid() not in {pid for _, pid in out}  # computed by the cluster's workers, not here
    with pytest.raises(ValueError, match="three is refused"):
        parallel_map(_fails_on_three, range(6), workers=2, backend="ray", address=cluster)


def test_the_backend_is_chosen_by_set_backend_or_the_environment(monkeypatch):
    set_backend(None)
    monkeypatch.setenv("IRL_GYM_BACKEND", "ray")
    monkeypatch.setenv("RAY_ADDRESS", "10.0.0.1:6379")
    assert current_backend() == ("ray", "10.0.0.1:6379")
    set_backend("local")
    assert current_backend()[0] == "local"
    set_backend(None)
    monkeypatch.setenv("IRL_GYM_BACKEND", "dask")
    with pytest.raises(ValueError, match="IRL_GYM_BACKEND must be one of"):
        current_backend()
    with pytest.raises(ValueError, match="backend must be one of"):
        set_backend("dask")


def _slow_pid(job):
    """Write this attempt's pid, then work for a while (the test kills the first attempt's process)."""
    marks, x = job
    pathlib.Path(marks, f"attempt-{os.getpid()}-{time.time_ns()}").write_text(str(os.getpid()))
    time.sleep(2.0)
    return x + 1


def test_a_task_whose_worker_is_killed_is_retried_and_gives_the_same_result(cluster, tmp_path):
    killed = []

    def kill_first_attempt():
        deadline = time.time() + 120
        while time.time() < deadline and not killed:
            marks = sorted(tmp_path.glob("attempt-*"))
            if marks:
                pid = int(marks[0].read_text())
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
            time.sleep(0.05)

    t = threading.Thread(target=kill_first_attempt)
    t.start()
    out = parallel_map(_slow_pid, [(str(tmp_path), 41)], workers=1, backend="ray", address=cluster)
    t.join()
    assert killed, "the worker was not found to kill"
    assert out == [42]
    pids = {int(p.read_text()) for p in tmp_path.glob("attempt-*")}
    assert len(pids) >= 2 and killed[0] in pids  # the task ran again in another worker process


@pytest.fixture(scope="module")
def cartpole_demos(tmp_path_factory):
    out = tmp_path_factory.mktemp("cp") / "demos"
    return record_demos("CartPole-v1", "irl_gym.envs.experts:cartpole", episodes=2, seed=0, out=out, max_steps=40)


def test_learn_through_the_cluster_equals_local_and_the_driver_writes_the_cache(cluster, cartpole_demos, tmp_path):
    d = demos.load(cartpole_demos)
    weights = {}
    for backend in ("local", "ray"):
        set_backend(backend, cluster if backend == "ray" else None)
        try:
            cache = tmp_path / backend
            reward, _ = learn(d, LearnConfig(candidates=4, rounds=0, bc_proposals=1, workers=2, cache_dir=str(cache)))
        finally:
            set_backend(None)
        weights[backend] = np.asarray(reward.weights)
        assert len(list((cache / "candidates").glob("*.npz"))) == 2 + 2 * 5  # the demos' replays and 5 candidates each
    np.testing.assert_array_equal(weights["ray"], weights["local"])


def _results(path: pathlib.Path) -> dict:
    r = json.loads((path / "results.json").read_text())
    r.pop("timings_s")
    r.pop("gifs")
    return r


def test_run_quick_through_the_cluster_gives_the_same_results(cluster, tmp_path, monkeypatch):
    monkeypatch.setenv("IRL_GYM_CACHE", str(tmp_path / "cache-local"))
    res = runner.invoke(app, ["run", "--quick", "--out", str(tmp_path / "local"), "--no-planner", "--backend", "local"])
    assert res.exit_code == 0, res.output + repr(res.exception)
    monkeypatch.setenv("IRL_GYM_CACHE", str(tmp_path / "cache-ray"))
    res = runner.invoke(app, ["run", "--quick", "--out", str(tmp_path / "ray"), "--no-planner", "--backend", "ray",
                              "--ray-address", cluster])
    set_backend(None)
    assert res.exit_code == 0, res.output + repr(res.exception)
    assert _results(tmp_path / "ray") == _results(tmp_path / "local")


def test_cli_refuses_a_ray_address_without_the_ray_backend(tmp_path):
    res = runner.invoke(app, ["evaluate", "random", "--env", "CartPole-v1", "--ray-address", "127.0.0.1:1"])
    assert res.exit_code == 2 and "--ray-address needs --backend ray" in res.output

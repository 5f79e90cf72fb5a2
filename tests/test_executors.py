"""Run executors: the local processes and Ray run the same runs to the same results, a Ray worker
killed mid-run is retried and resumes to the uninterrupted result, and bad requests are one clear
error. Ray runs on a local instance started here (two CPUs), as a laptop user would get it."""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from etnapatrol.runs.config import RunConfig
from etnapatrol.runs.executors import LocalExecutor, RayExecutor, make_executor, train_many
from etnapatrol.runs.store import CHECKPOINT_FILE, EPISODES_FILE, LOCK_FILE, TIMING_COLUMNS

ray = pytest.importorskip("ray", reason="the Ray backend's tests need ray (pinned in environment.lock)")


@pytest.fixture(scope="module")
def local_ray():
    try:
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    except Exception as exc:  # noqa: BLE001 - Ray's own 30 s raylet start limit, hit on a loaded machine
        if "timed out during startup" not in str(exc):
            raise
        ray.shutdown()  # start the local Ray once more; the tests themselves are not retried
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, configure_logging=False)
    yield ray
    ray.shutdown()


def _configs(episodes: int = 4, seeds=(0, 1)) -> list[RunConfig]:
    budget = {"name": "smoke", "episodes": episodes, "max_steps": 30, "agent_overrides": {"batch_size": 16}}
    return [RunConfig.create(map="etna", preset="ddqn", budget=budget, seed=s) for s in seeds]


def _same_learning(run_a, run_b) -> None:
    a, b = run_a.episodes, run_b.episodes
    assert set(a) == set(b)
    for column in a:
        if column not in TIMING_COLUMNS:
            np.testing.assert_array_equal(a[column], b[column], err_msg=column)
    wa, wb = run_a.load_agent("last"), run_b.load_agent("last")
    for (name, pa), pb in zip(wa.q_net.state_dict().items(), wb.q_net.state_dict().values()):
        torch.testing.assert_close(pa, pb, rtol=0, atol=0, msg=name)


def test_the_executors_of_each_backend():
    assert isinstance(make_executor("local", workers=3), LocalExecutor)
    ray_executor = make_executor("ray", workers=2)
    assert isinstance(ray_executor, RayExecutor) and ray_executor.num_cpus == 2
    assert make_executor("ray", address="auto").num_cpus is None  # a cluster has its own CPUs
    with pytest.raises(ValueError, match="unknown backend 'dask'; choose one of: local, ray"):
        make_executor("dask")
    with pytest.raises(ValueError, match="address is for the ray backend"):
        make_executor("local", address="auto")
    with pytest.raises(ValueError, match="workers must be a positive integer"):
        make_executor("local", workers=0)


def test_no_ray_cluster_to_join_is_one_clear_error(monkeypatch):
    # before the module's local Ray starts (tests run in file order); "auto" finds no cluster here
    assert not ray.is_initialized()
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    with pytest.raises(ConnectionError, match="no Ray cluster at address 'auto'.*ray start --head"):
        RayExecutor(address="auto").connect()


def test_ray_runs_the_local_processes_runs_to_the_same_results(local_ray, tmp_path):
    configs = _configs()
    by_ray = train_many(configs, tmp_path / "ray", backend="ray", progress=False)
    by_processes = train_many(configs, tmp_path / "local", backend="local", workers=2, progress=False)
    assert [r.hash for r in by_ray] == [r.hash for r in by_processes] == [c.run_hash() for c in configs]
    for a, b in zip(by_ray, by_processes):
        assert a.is_done and b.is_done
        _same_learning(a, b)
    # finished runs are cache hits: nothing is submitted again
    start = time.perf_counter()
    again = train_many(configs, tmp_path / "ray", backend="ray", progress=False)
    assert [r.hash for r in again] == [r.hash for r in by_ray] and time.perf_counter() - start < 5


def test_a_bad_run_fails_alone_on_ray_with_its_own_message(local_ray, tmp_path):
    from etnapatrol.runs.executors import TrainManyError

    good, = _configs(seeds=(0,))
    bad = good.replace(env={**good.env, "reward": "nonsense"})  # fails in the task, not before
    with pytest.raises(TrainManyError) as caught:
        train_many([good, bad], tmp_path, backend="ray", progress=False)
    error = caught.value
    assert list(error.failures) == [bad.run_hash()]
    assert "invalid environment parameter reward='nonsense'" in str(error)
    assert isinstance(error.failures[bad.run_hash()], ValueError) and "RayTaskError" not in str(error)
    assert error.runs[0] is not None and error.runs[0].is_done


def _lock_holder(lock: Path) -> int | None:
    """The pid of the process that has ``lock`` open (the one training the run), from /proc."""
    target = str(lock.resolve())
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit() or int(proc.name) == os.getpid():
            continue
        try:
            for fd in (proc / "fd").iterdir():
                if os.readlink(fd) == target:
                    return int(proc.name)
        except OSError:
            continue
    return None


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="finds the worker through /proc")
def test_a_killed_ray_worker_is_retried_and_resumes_to_the_uninterrupted_result(local_ray, tmp_path):
    config, = _configs(episodes=16, seeds=(3,))
    run_dir = tmp_path / "ray" / config.run_hash()
    outcome: dict = {}

    def sweep():
        try:
            outcome["runs"] = train_many([config], tmp_path / "ray", backend="ray", progress=False,
                                         checkpoint_every=2)
        except BaseException as exc:  # noqa: BLE001 - re-raised in the test thread below
            outcome["error"] = exc

    thread = threading.Thread(target=sweep)
    thread.start()
    killed = None
    deadline = time.monotonic() + 240
    while killed is None and time.monotonic() < deadline and thread.is_alive():
        episodes = run_dir / EPISODES_FILE
        if (run_dir / CHECKPOINT_FILE).is_file() and episodes.is_file() and \
                len(episodes.read_text().splitlines()) > 4:
            pid = _lock_holder(run_dir / LOCK_FILE)
            if pid is not None:
                os.kill(pid, signal.SIGKILL)
                killed = (pid, len(episodes.read_text().splitlines()) - 1)
        time.sleep(0.05)
    thread.join(timeout=600)
    assert not thread.is_alive(), "the retried run did not finish in 10 minutes"
    assert killed is not None, "the run ended before its worker could be killed (make it longer)"
    assert killed[1] < 16, "the worker was killed after its last episode"
    if "error" in outcome:
        raise outcome["error"]
    resumed, = outcome["runs"]
    assert resumed.is_done

    # the same run, uninterrupted, on one torch thread as a Ray task has
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        uninterrupted, = train_many([config], tmp_path / "local", workers=1, progress=False, checkpoint_every=2)
    finally:
        torch.set_num_threads(threads)
    _same_learning(resumed, uninterrupted)


def test_ray_stays_off_the_env_and_agent_import_path():
    import subprocess

    code = ("import sys, etnapatrol, etnapatrol.problem.env, etnapatrol.learning.agent, etnapatrol.runs.training, "
            "etnapatrol.runs.executors; print('ray' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"

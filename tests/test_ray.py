"""Ray fan-out with a local Ray instance (``make test-all``; skipped without Ray)."""

from __future__ import annotations

import pytest

ray = pytest.importorskip("ray")

from taps_gym import leaderboard as lb  # noqa: E402
from taps_gym.scenarios import load_suite  # noqa: E402

pytestmark = pytest.mark.ray


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()


def test_leaderboard_on_ray_equals_local(local_ray, tmp_path):
    suite = load_suite("smoke")
    local = lb.run_leaderboard(suite, ["passive", "lqr"], [0, 1], None, plots=False)
    from taps_gym.distributed import RayExecutor

    remote = lb.run_leaderboard(
        suite, ["passive", "lqr"], [0, 1], tmp_path, plots=False, executor=RayExecutor("auto")
    )
    assert [(r.agent, r.scenario, r.J_per_seed) for r in remote.rows] == [
        (r.agent, r.scenario, r.J_per_seed) for r in local.rows
    ]
    assert (tmp_path / "leaderboard.csv").is_file()


def test_training_sweep_runs_as_ray_tune_trials(local_ray, tmp_path):
    from taps_gym.distributed import sweep_on_ray

    runs = [
        {
            "algo": "ppo",
            "suite": "smoke",
            "timesteps": 256,
            "seed": s,
            "out": str(tmp_path / f"seed{s}"),
            "n_envs": 4,
            "hyperparams": {"n_steps": 64, "batch_size": 64, "n_epochs": 1},
            "eval_every": 256,
            "eval_seeds": 1,
            "log": None,
        }
        for s in (0, 1)
    ]
    results = sweep_on_ray("auto", runs, storage=str(tmp_path / "tune"))
    assert [r["run"]["seed"] for r in results] == [0, 1]
    for r in results:
        assert (tmp_path / f"seed{r['run']['seed']}" / "model.zip").is_file()
        assert r["cost_ratio_vs_mpc"] > 0

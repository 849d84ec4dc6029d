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
    remote = lb.run_leaderboard(suite, ["passive", "lqr"], [0, 1], tmp_path, plots=False, ray_address="auto")
    assert [(r.agent, r.scenario, r.J_per_seed) for r in remote.rows] == [
        (r.agent, r.scenario, r.J_per_seed) for r in local.rows
    ]
    assert (tmp_path / "leaderboard.csv").is_file()

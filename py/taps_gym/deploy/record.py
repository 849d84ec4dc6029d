"""``taps record``: sim episodes in the deploy session's MCAP schema.

Each step of each episode writes the same topics a deploy session writes (body
state with the sensors the car would measure, reference, the agent's command, the
applied command as its actuator speed, attitude), so ``taps replay`` and any MCAP
viewer treat both alike. The true state x and outputs y are in ``/body/state``; the
estimate topic holds the true state and road (there is no estimator in the env).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from taps_gym.config import ACTUATOR, ACTUATOR_SPEED
from taps_gym.deploy.estimator import ActuatorLpf, sensor_matrix
from taps_gym.deploy.mcaplog import SessionLog
from taps_gym.model import linear_system

__all__ = ["RecordSummary", "record_suite"]


@dataclass
class RecordSummary:
    path: str
    episodes: int
    steps: int
    messages: int
    cost: dict[str, float]


def record_suite(
    agent_name: str,
    suite: str,
    out: str | Path,
    *,
    seeds: int = 0,
    duration: float | None = None,
    on_episode: Callable[[str, int, int], None] | None = None,
) -> RecordSummary:
    """Run ``agent_name`` on every scenario × seed of ``suite`` and write one MCAP file.

    ``seeds``: per scenario (0: the suite's own); ``duration``: the episode length in s (None: the
    suite's).
    """
    from taps_gym.envs import FullCarEnv
    from taps_gym.registry import resolve_agent
    from taps_gym.scenarios import load_suite

    s = load_suite(suite)
    factory = resolve_agent(agent_name)
    plan: list[dict[str, Any]] = []
    for spec in s:
        for seed in range(seeds or spec.seeds):
            kw = {**spec.env_kwargs(**({"duration": duration} if duration else {})), **factory.env_options}
            plan.append({"episode": len(plan), "scenario": spec.key, "seed": seed, "env": kw})
    log = SessionLog(out, "sim", {"agent": agent_name, "suite": s.name, "episodes": plan})
    t_ns = 1_000_000_000
    steps = 0
    cost: dict[str, list[float]] = {}
    try:
        for ep in plan:
            kw = dict(ep["env"])
            scenario = kw.pop("scenario")
            env = FullCarEnv(scenario, **kw)
            agent = factory.build(env)
            system = linear_system(env.params, env.dt)
            cs, lpf, travel = (
                sensor_matrix(system),
                ActuatorLpf.from_system(system),
                float(env.params["travel_limit"]),
            )
            layout = env.obs_layout
            obs, _ = env.reset(seed=ep["seed"])
            dt_ns = round(env.dt * 1e9)
            J = 0.0
            for k in range(env.max_episode_steps):
                x = env.state
                o = layout.unscale(obs)
                e = int(ep["episode"])
                log.body(t_ns, k, cs @ x, x=x, y=system.Cd @ x, episode=e)
                log.reference(t_ns, k, layout["reference"].take(o)[0], episode=e)
                road = layout["road"].take(o)
                log.estimate(t_ns, k, x, road[0], episode=e, road_preview=road)
                action, _ = agent.predict(obs, deterministic=True)
                action = np.asarray(action, dtype=np.float64).reshape(4)
                u = np.clip(action, -1.0, 1.0) * travel
                v = lpf.speed_for_demand(x[ACTUATOR], x[ACTUATOR_SPEED], u)
                log.agent(t_ns, k, action, u, v, episode=e)
                log.supervised(t_ns, k, "ACTIVE", "ACTIVE", "NONE", v, u, False, episode=e)
                obs, reward, _, truncated, _ = env.step(action.astype(np.float32))
                J -= float(reward)
                t_ns += dt_ns
                steps += 1
                if truncated:
                    break
            cost.setdefault(ep["scenario"], []).append(J)
            t_ns += 1_000_000_000  # a one-second gap between episodes
            if on_episode is not None:
                on_episode(ep["scenario"], ep["episode"], len(plan))
    finally:
        messages = log.messages
        log.close()
    return RecordSummary(
        str(out), len(plan), steps, messages, {k: float(np.mean(v)) for k, v in cost.items()}
    )

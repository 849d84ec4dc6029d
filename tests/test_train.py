"""RL training (docs/design.md §7, RL): SB3 on the registered id, `taps train` with resume, the policy
loader and its space checks, the suite VecEnv, and every shipped policy on the smoke suite."""

from __future__ import annotations

import json
import warnings

import gymnasium as gym
import numpy as np
import pytest
import taps_gym
import torch
from gymnasium import spaces
from taps_gym import ConfigError, FullCarEnv, ObservationError
from taps_gym.rollout import rollout
from taps_gym.sb3 import TapsVecEnv
from taps_gym.scenarios import load_suite
from taps_gym.train import (
    REWARD_SCALE,
    SuiteVecEnv,
    load_hyperparams,
    load_policy,
    shipped_policies,
    split_hyperparams,
    train,
)

pytestmark = pytest.mark.filterwarnings("ignore:The `render_mode` attribute is not defined:UserWarning")

SMOKE_HP = {"n_steps": 64, "batch_size": 64, "n_epochs": 2}


@pytest.fixture(autouse=True)
def one_torch_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny MLPs on a shared machine
    yield
    torch.set_num_threads(threads)


def _sb3_make_vec_env_trains_ppo_and_evaluates(env_kwargs):
    from stable_baselines3 import PPO
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy

    venv = make_vec_env(taps_gym.ENV_ID, n_envs=2, seed=0, env_kwargs=env_kwargs)
    model = PPO("MlpPolicy", venv, n_steps=256, batch_size=128, n_epochs=2, seed=0, device="cpu")
    model.learn(total_timesteps=2048)
    assert model.num_timesteps >= 2048
    mean, std = evaluate_policy(model, venv, n_eval_episodes=4, deterministic=True)
    # The sine road is not random: every deterministic episode is the same, and its return
    # is minus the summed stage cost of a rollout of the same policy on a fresh env.
    env = taps_gym.FullCarEnv(**{k: v for k, v in env_kwargs.items() if k != "render_mode"})
    obs, _ = env.reset(seed=0)
    total, truncated = 0.0, False
    while not truncated:
        action, _ = model.predict(obs, deterministic=True)
        obs, _, _, truncated, info = env.step(action)
        total -= info["cost_tracking"] + info["cost_control"]
    np.testing.assert_allclose(mean, total, rtol=1e-5)
    assert std < 1e-6 * abs(mean)


def test_sb3_make_vec_env_trains_ppo_and_evaluates():
    # make_vec_env asks for render_mode="rgb_array" unless env_kwargs names one.
    _sb3_make_vec_env_trains_ppo_and_evaluates(
        {"scenario": "sine/zero", "duration": 1.0, "render_mode": None}
    )


def test_sb3_make_vec_env_with_its_default_render_mode():
    _sb3_make_vec_env_trains_ppo_and_evaluates({"scenario": "sine/zero", "duration": 1.0})


# --------------------------------------------------------------------------- SuiteVecEnv


def test_suite_vec_env_splits_cars_and_scales_the_reward():
    venv = SuiteVecEnv("smoke", n_envs=5, seed=0, duration=0.1)
    assert venv.num_envs == 5 and venv.observation_space.shape == (232,)
    assert venv.scenario_of_env == ["flat/step"] * 2 + ["single-side/zero"] * 2 + ["iso-c/zero"]
    assert venv.obs_layout.scaled and venv.env_options == {
        "scaled": True,
        "preview_steps": 20,
        "obs_mode": "full",
    }
    obs = venv.reset()
    assert obs.shape == (5, 232) and obs.dtype == np.float32
    # The same cars, unscaled reward: one TapsVecEnv per scenario seeded like the suite env.
    seeds = venv.seed(3)
    obs = venv.reset()
    ref = TapsVecEnv(num_envs=2, scenario="single-side/zero", duration=0.1, scaled=True)
    ref.seed(seeds[2])
    np.testing.assert_array_equal(obs[2:4], ref.reset())
    rng = np.random.default_rng(0)
    total = np.zeros(5)
    for k in range(10):
        actions = rng.uniform(-1, 1, (5, 4)).astype(np.float32)
        obs, rewards, dones, infos = venv.step(actions)
        ref_obs, ref_rewards, ref_dones, ref_infos = ref.step(actions[2:4])
        # Bit for bit what the scenario's own TapsVecEnv gives, reward times the scale in float32.
        np.testing.assert_array_equal(obs[2:4], ref_obs)
        np.testing.assert_array_equal(rewards[2:4], ref_rewards * np.float32(REWARD_SCALE))
        np.testing.assert_array_equal(dones[2:4], ref_dones)
        for i in (2, 3):
            if dones[i]:
                np.testing.assert_array_equal(
                    infos[i]["terminal_observation"], ref_infos[i - 2]["terminal_observation"]
                )
        costs = np.array([info["cost"] for info in infos])
        np.testing.assert_allclose(rewards, -REWARD_SCALE * costs, rtol=1e-6)
        total += costs
        assert dones.all() == (k == 9)
    # Episode end: unscaled episode cost, terminal observation, truncation flag.
    for i, info in enumerate(infos):
        assert info["episode_cost"] == pytest.approx(total[i])
        assert info["TimeLimit.truncated"] is True and info["terminal_observation"].shape == (232,)
    assert venv.get_attr("scenario", [0, 4]) == ["flat/step", "iso-c/zero"]
    # The next step drops the episode-end keys again; the cost stays.
    _, _, dones, infos = venv.step(np.zeros((5, 4), np.float32))
    assert not dones.any()
    assert all(set(info) == {"cost"} for info in infos)


def test_suite_vec_env_seeds_are_reproducible_and_differ_per_scenario():
    a = SuiteVecEnv("smoke", n_envs=3, seed=7, scenarios=["iso-c/zero"] * 3)
    b = SuiteVecEnv("smoke", n_envs=3, seed=7, scenarios=["iso-c/zero"] * 3)
    np.testing.assert_array_equal(a.reset(), b.reset())
    obs = a.reset()  # the same scenario thrice: different roads from the per-scenario seeds
    assert not np.array_equal(obs[0], obs[1])
    c = SuiteVecEnv("smoke", n_envs=3, seed=8, scenarios=["iso-c/zero"] * 3)
    b.reset()
    c.reset()
    for _ in range(30):
        o1, *_ = b.step(np.zeros((3, 4), np.float32))
        o2, *_ = c.step(np.zeros((3, 4), np.float32))
    assert not np.array_equal(o1, o2)


def test_suite_vec_env_rejects_bad_options():
    with pytest.raises(ConfigError, match=r"n_envs.*>= 3"):
        SuiteVecEnv("smoke", n_envs=2)
    with pytest.raises(ConfigError, match="reward_scale"):
        SuiteVecEnv("smoke", n_envs=3, reward_scale=-1.0)
    with pytest.raises(ConfigError, match="reward_scale"):
        SuiteVecEnv("smoke", n_envs=3, reward_scale="big")


def test_passive_reward_scale_normalizes_each_scenario():
    venv = SuiteVecEnv("smoke", n_envs=3, seed=0, reward_scale="passive")
    scales = venv.scenario_reward_scale
    assert set(scales) == {"flat/step", "single-side/zero", "iso-c/zero"}
    assert scales["iso-c/zero"] > 10 * scales["flat/step"]  # the small-cost case is weighted up


# --------------------------------------------------------------------------- hyperparameters


@pytest.mark.parametrize("algo", ["ppo", "sac", "td3"])
def test_hyperparameter_files_parse(algo):
    hp, path = load_hyperparams(algo)
    parts = split_hyperparams(algo, hp, str(path))
    assert parts["n_envs"] >= 11 and parts["n_timesteps"] > 0
    assert parts["kwargs"]["policy_kwargs"]["net_arch"] in ([64, 64], {"pi": [64, 64], "vf": [64, 64]})
    assert parts["env_kwargs"]["reward_scale"] == REWARD_SCALE


def test_unknown_hyperparameter_is_named():
    hp, path = load_hyperparams("ppo", overrides={"learning_rat": 1e-3})
    with pytest.raises(ConfigError, match="unknown hyperparameter `learning_rat`"):
        split_hyperparams("ppo", hp, str(path))
    with pytest.raises(ConfigError, match="names 'os'"):
        split_hyperparams("ppo", {**hp, "learning_rate": 1e-3, "policy_kwargs": "dict(x=os.system)"}, "x")


# --------------------------------------------------------------------------- taps train


def test_train_resume_and_load(tmp_path):
    out = tmp_path / "ppo"
    lines: list[str] = []
    train("ppo", "smoke", 512, seed=0, out=out, n_envs=3, hyperparams=SMOKE_HP, eval_every=256,
          eval_seeds=1, checkpoint_every=192, log=lines.append)  # fmt: skip
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["status"] == "done" and cfg["algo"] == "ppo" and cfg["num_timesteps"] >= 512
    assert cfg["env_options"] == {"scaled": True, "preview_steps": 20, "obs_mode": "full"}
    assert cfg["train_env"]["reward_scale"] == REWARD_SCALE and cfg["versions"]["stable_baselines3"]
    assert cfg["eval"]["history"] and all("cost_ratio_vs_mpc" in e for e in cfg["eval"]["history"])
    assert any("J/J_mpc" in line for line in lines)
    # Before any training episode ends the line says so, never "nan" (3 cars, 200-step episodes:
    # the first evaluation at 256 steps comes before any episode has ended).
    progress = [line for line in lines if "train ep J" in line]
    assert progress and not any("nan" in line for line in progress), progress
    assert "no episode ended yet" in progress[0]
    assert (out / "model.zip").is_file() and (out / "vecnormalize.pkl").is_file()
    assert list((out / "tb").glob("ppo_1/events.out.tfevents.*"))
    assert (out / "best" / "model.zip").is_file()
    first = sorted((out / "checkpoints").glob("rl_model_*_steps.zip"))
    assert first

    with pytest.raises(ConfigError, match="already holds a run"):
        train("ppo", "smoke", 768, seed=0, out=out, log=None)
    steps_before = cfg["num_timesteps"]
    train("ppo", "smoke", steps_before + 256, seed=0, out=out, resume=True, log=lines.append)
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["num_timesteps"] >= steps_before + 256 and cfg["resumed_from"].endswith(
        f"_{steps_before}_steps.zip"
    )
    assert len(sorted((out / "checkpoints").glob("rl_model_*_steps.zip"))) > len(first)
    assert any(line.startswith("resuming PPO") for line in lines)

    policy = load_policy(out)
    assert policy.algo == "ppo" and policy.vec_normalize is not None
    assert policy.env_options == cfg["env_options"]
    spec = load_suite("smoke")["flat/step"]
    env = spec.make_vec(2, **policy.env_options)
    policy.check_env(env)
    obs, _ = env.reset(seed=[0, 1])
    actions, _ = policy.predict(obs)
    assert actions.shape == (2, 4) and np.isfinite(actions).all() and np.abs(actions).max() <= 1
    assert policy.predict(obs[0])[0].shape == (4,)
    with pytest.raises(ObservationError, match="observation dim 232"):
        policy.predict(obs[:, :100])
    # Checkpoints load too, with their own VecNormalize statistics.
    ckpt = load_policy(first[0])
    assert ckpt.algo == "ppo" and ckpt.vec_normalize is not None


def test_train_off_policy_algorithms(tmp_path):
    small = {"buffer_size": 2000, "learning_starts": 60, "gradient_steps": 1, "batch_size": 32}
    for algo in ("sac", "td3"):
        out = train(algo, "smoke", 150, seed=1, out=tmp_path / algo, n_envs=3, hyperparams=small,
                    eval_seeds=1, log=None)  # fmt: skip
        assert list((out / "checkpoints").glob("rl_model_replay_buffer_*_steps.pkl"))
        out = train(algo, "smoke", 210, seed=1, out=out, resume=True, log=None)
        assert len(list((out / "checkpoints").glob("rl_model_replay_buffer_*_steps.pkl"))) == 1  # newest only
        policy = load_policy(out)
        assert policy.algo == algo and policy.vec_normalize is None
        traj = rollout(load_suite("smoke")["iso-c/zero"], policy, [0], **policy.env_options)
        assert np.isfinite(traj.cost).all()


def test_cli_train_and_eval(tmp_path):
    from taps_gym.cli import app
    from typer.testing import CliRunner

    runner = CliRunner()
    out = tmp_path / "run"
    args = [
        "train",
        "--algo",
        "ppo",
        "--suite",
        "smoke",
        "--timesteps",
        "192",
        "--n-envs",
        "3",
        "--out",
        str(out),
    ]
    hp = ["-p", "n_steps=64", "-p", "batch_size=64", "-p", "n_epochs=1", "--eval-seeds", "1", "--quiet"]
    res = runner.invoke(app, args + hp)
    assert res.exit_code == 0, res.output
    assert (out / "model.zip").is_file()
    res = runner.invoke(app, args + hp)
    assert res.exit_code == 2 and "already holds a run" in res.output
    res = runner.invoke(app, [*args[:-2], "--out", str(tmp_path / "x"), "-p", "learning_rat=1"])
    assert res.exit_code == 2 and "learning_rat" in res.output
    report = tmp_path / "eval.json"
    res = runner.invoke(
        app, ["eval", str(out), "lqr", "--suite", "smoke", "--seeds", "1", "--json", str(report)]
    )
    assert res.exit_code == 0, res.output
    assert "J/J_passive" in res.output
    data = json.loads(report.read_text())["results"]
    assert set(data) == {"flat/step", "single-side/zero", "iso-c/zero"}
    assert all(row["lqr"] < row["passive_J"] for row in data.values())
    res = runner.invoke(app, ["eval", "nosuch-agent", "--suite", "smoke"])
    assert res.exit_code == 2 and "unknown agent 'nosuch-agent'; valid: passive, lqr, mpc" in res.output


# --------------------------------------------------------------------------- bad models


def _save(model, path):
    model.save(path)
    return path


def test_observation_space_mismatch_names_the_dimension(tmp_path):
    from stable_baselines3 import PPO

    short = TapsVecEnv(num_envs=1, scenario="sine/zero", preview_steps=5, scaled=True)  # 22 + 10 * 6 = 82
    zip_path = _save(PPO("MlpPolicy", short, n_steps=64, batch_size=64, device="cpu"), tmp_path / "short.zip")
    policy = load_policy(zip_path)  # no config.json: the algorithm is found, H inferred from the dim
    assert policy.algo == "ppo" and policy.env_options["preview_steps"] == 5
    env = FullCarEnv(scenario="sine/zero", scaled=True)
    with pytest.raises(ConfigError, match=r"model expects observation dim 82, env gives 232"):
        load_policy(zip_path, env=env)
    with pytest.raises(ConfigError, match="preview_steps=20"):
        policy.check_env(gym.make(taps_gym.ENV_ID, scenario="sine/zero", scaled=True))
    # The matching env passes; the same dims with unscaled observations do not.
    policy.check_env(FullCarEnv(scenario="sine/zero", preview_steps=5, scaled=True))
    with pytest.raises(ConfigError, match="scaled=True observations, env gives scaled=False"):
        policy.check_env(FullCarEnv(scenario="sine/zero", preview_steps=5))


class _ThreeActuators(gym.Env):
    observation_space = spaces.Box(-np.inf, np.inf, (232,), np.float32)
    action_space = spaces.Box(-1.0, 1.0, (3,), np.float32)

    def reset(self, *, seed=None, options=None):
        return np.zeros(232, np.float32), {}

    def step(self, action):
        return np.zeros(232, np.float32), 0.0, False, True, {}


def test_action_space_mismatch_names_the_dimension(tmp_path):
    from stable_baselines3 import SAC

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = SAC("MlpPolicy", _ThreeActuators(), buffer_size=10, device="cpu")
    zip_path = _save(model, tmp_path / "three.zip")
    with pytest.raises(ConfigError, match=r"model expects action dim 3, env gives 4"):
        load_policy(zip_path, env=TapsVecEnv(num_envs=2, scenario="sine/zero", scaled=True))


def test_not_a_model_is_a_config_error(tmp_path):
    bad = tmp_path / "model.zip"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ConfigError, match="no algorithm could load it"):
        load_policy(tmp_path)
    with pytest.raises(ConfigError, match="does not exist"):
        load_policy(tmp_path / "missing")


# --------------------------------------------------------------------------- shipped policies


def test_ppo_and_sac_are_shipped():
    shipped = shipped_policies()
    assert {"ppo", "sac"} <= set(shipped)
    for name, d in shipped.items():
        # `sac` (actor [256, 256], twin critics [128, 128] and their target copy) is 1.35 MB.
        assert (d / "model.zip").stat().st_size < 1_500_000, name
        cfg = json.loads((d / "config.json").read_text())
        # `ppo-robust` is a run on the paper suite with the robustness track's randomization.
        assert cfg["algo"] == name.split("-")[0] and cfg["suite"].startswith("paper")
        assert cfg["status"] in ("done", "best")
        assert "taps train" in cfg["command"] or "taps distill" in cfg["command"]
        assert cfg["env_options"]["scaled"] is True


@pytest.mark.parametrize("name", sorted(shipped_policies()))
def test_shipped_policy_runs_on_smoke(name):
    policy = load_policy(shipped_policies()[name])
    nominal = json.loads((shipped_policies()[name] / "config.json").read_text())["suite"] == "paper"
    for spec in load_suite("smoke"):
        env = spec.make_vec(1, **policy.env_options)
        policy.check_env(env)
        traj = rollout(spec, policy, [0], **policy.env_options)
        assert traj.u.shape == (200, 1, 4) and np.isfinite(traj.cost).all()
        # The env applies what the policy asked: its demand u is the action (SB3's [-1, 1] box)
        # times the travel limit, and `clipped` counts exactly the components outside the box.
        limit = env.params["travel_limit"]
        obs, _ = env.reset(seed=[0])
        for _ in range(50):
            action, _ = policy.predict(obs, deterministic=True)
            obs, _, _, _, info = env.step(np.asarray(action, dtype=np.float32))
            a = np.asarray(action, dtype=np.float64)
            np.testing.assert_allclose(info["u"], limit * np.clip(a, -1.0, 1.0), rtol=1e-6, atol=1e-9)
            assert info["clipped"][0] == int((np.abs(a) > 1.0).sum())
        env.close()
        if nominal and spec.reference != "zero":  # tracking a step: far better than doing nothing
            assert traj.cost[0] < 0.1 * rollout(spec, None, [0]).cost[0], (name, spec.name)

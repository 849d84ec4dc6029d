"""MPC distillation (issue 11): BC reduces the imitation loss, DAgger labels the states the student
visited, the distilled run loads like any `taps train` run and drives close to the expert, and the
per-scenario reward scales are applied exactly per scenario."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from taps_gym import ConfigError
from taps_gym.agents import MPC
from taps_gym.distill import (
    DISTILL_DEFAULTS,
    bc_fit,
    collect,
    distill,
    experts_for,
    imitation_loss,
    load_distill_config,
    scenario_weights,
)
from taps_gym.rollout import rollout
from taps_gym.scenarios import load_suite
from taps_gym.train import SuiteVecEnv, _derive_seed, load_policy

pytestmark = pytest.mark.filterwarnings("ignore:The `render_mode` attribute is not defined:UserWarning")


@pytest.fixture(autouse=True)
def one_torch_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _student_policy(venv, seed=0):
    from stable_baselines3 import PPO

    model = PPO(
        "MlpPolicy", venv, seed=seed, device="cpu", n_steps=16, batch_size=16,
        policy_kwargs={"net_arch": {"pi": [64, 64], "vf": [16]}, "activation_fn": torch.nn.Tanh},
    )  # fmt: skip
    return model


def test_expert_labels_are_the_mpc_actions_and_bc_reduces_the_imitation_loss():
    venv = SuiteVecEnv("smoke", n_envs=3, seed=1, duration=1.0)
    experts = experts_for(venv)
    obs, act, scen, by_student, _ = collect(venv, experts, 60)
    assert obs.shape == (180, 232) and act.shape == (180, 4) and not by_student.any()
    np.testing.assert_array_equal(scen[:3], [0, 1, 2])  # rows step by step, cars in scenario order
    # Each label is what a fresh MPC of that scenario says for that observation (no state leaks
    # between scenarios; a fresh warm start changes iterations, not the answer).
    suite = load_suite("smoke")
    for j, spec in enumerate(suite):
        fresh = MPC.from_spec(spec.name, duration=1.0, scaled=True, preview_steps=20, dt=spec.dt)
        rows = np.flatnonzero(scen == j)
        np.testing.assert_allclose(fresh.predict(obs[rows])[0], act[rows], atol=1e-6)
    assert np.abs(act).max() > 1e-3  # the expert acts
    model = _student_policy(venv)
    mean, std = obs.mean(0), obs.std(0) + 1e-8
    x = (obs - mean) / std
    w = scenario_weights(act, scen, 3)
    before = imitation_loss(model.policy, x, act, w)
    losses, _ = bc_fit(model.policy, x, act, weights=w, epochs=40, batch_size=64, learning_rate=1e-3)
    after = imitation_loss(model.policy, x, act, w)
    assert losses[-1] < 0.5 * losses[0]
    assert after < 0.2 * before, (before, after)


def test_scenario_weights_make_every_scenario_weigh_the_same():
    act = np.array([[1.0, 1, 1, 1], [1.0, 1, 1, 1], [0.1, 0.1, 0.1, 0.1]], np.float32)
    scen = np.array([0, 0, 1])
    w = scenario_weights(act, scen, 2)
    # Weighted mean squared action per scenario is equal: 1 * w0 == 0.01 * w1.
    assert w[0] == w[1] and w[2] == pytest.approx(100 * w[0])
    assert w.mean() == pytest.approx(1.0)


def test_dagger_adds_the_states_the_student_visited():
    # A student that always outputs a constant action, run with beta = 0: the collected states
    # are exactly those of that policy driving the same cars, labelled by the expert.
    const = np.array([0.3, -0.2, 0.1, 0.0], np.float32)

    def student(o):
        return np.tile(const, (o.shape[0], 1))

    venv = SuiteVecEnv("smoke", n_envs=3, seed=5, duration=1.0)
    experts = experts_for(venv)
    obs, act, _, by_student, _ = collect(venv, experts, 30, student=student, beta=0.0)
    assert by_student.all()
    ref = SuiteVecEnv("smoke", n_envs=3, seed=5, duration=1.0)
    o = ref.reset()
    visited = []
    for _ in range(30):
        visited.append(o)
        o, *_ = ref.step(np.tile(const, (3, 1)))
    np.testing.assert_array_equal(obs, np.concatenate(visited))
    # The labels are the expert's, not the student's.
    ref_experts = experts_for(ref)
    labels = np.concatenate([
        np.concatenate([e.predict(v[sl])[0] for e, sl in zip(ref_experts, ref._slices, strict=True)])
        for v in visited
    ])  # fmt: skip
    np.testing.assert_allclose(act, labels, atol=1e-6)
    assert not np.allclose(act, const)
    # The mixture: beta = 1 never asks the student, 0.5 asks it about half of the time.
    _, _, _, mixed, _ = collect(venv, experts, 40, student=student, beta=0.5, rng=np.random.default_rng(0))
    assert 0.3 < mixed.mean() < 0.7
    with pytest.raises(ConfigError, match="beta"):
        collect(venv, experts, 1, beta=0.5)


SMALL_NET = "dict(net_arch=dict(pi=[64, 64], vf=[16]), activation_fn=nn.Tanh)"


@pytest.fixture(scope="module")
def distilled(tmp_path_factory):
    torch.set_num_threads(1)
    return distill(
        "smoke", 0, tmp_path_factory.mktemp("distill") / "run", n_envs=6, eval_seeds=1, log=None,
        overrides={"expert_steps": 200, "rounds": 1, "round_steps": 100, "epochs": 15, "round_epochs": 8},
        hyperparams={"policy_kwargs": SMALL_NET},
    )  # fmt: skip


def test_distilled_run_loads_and_drives_within_a_factor_of_the_expert(distilled):
    out = distilled
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["algo"] == "ppo" and cfg["method"] == "distill"
    assert [h["stage"] for h in cfg["history"]] == ["bc", "dagger1"]
    assert cfg["history"][1]["samples"] == 6 * 300 and cfg["history"][1]["student_rows"] > 0
    assert (out / "vecnormalize.pkl").is_file()
    policy = load_policy(out)
    assert policy.algo == "ppo" and policy.vec_normalize is not None
    # On a held-out seed of the smoke suite, after 18 s of distillation on 1 800 samples: the
    # student within 1.5x the MPC on flat/step and within 3x on single-side/zero (about 1.1x and
    # 1.9x here), where passive costs 60x and 200x the MPC.
    for name, factor in (("flat/step", 1.5), ("single-side/zero", 3.0)):
        spec = load_suite("smoke")[name]
        seeds = [20_000]
        j_student = float(rollout(spec, policy, seeds, **policy.env_options).cost.mean())
        env = spec.make_vec(1, **policy.env_options)
        j_mpc = float(rollout(spec, MPC.from_env(env), seeds, **policy.env_options).cost.mean())
        j_passive = float(rollout(spec, None, seeds, **policy.env_options).cost.mean())
        assert j_student < factor * j_mpc, (name, j_student, j_mpc, j_passive)
        assert j_passive > 20 * j_mpc
    with pytest.raises(ConfigError, match="already holds a run"):
        distill("smoke", 0, out, n_envs=3, log=None)


def test_distill_config_names_unknown_keys():
    _, cfg, _ = load_distill_config()
    assert set(cfg) == set(DISTILL_DEFAULTS)
    with pytest.raises(ConfigError, match="`distill` key `round`"):
        load_distill_config(overrides={"round": 2})
    with pytest.raises(ConfigError, match=r"`distill.beta`: 1.5 \(allowed: a number in \[0.0, 1.0\]\)"):
        load_distill_config(overrides={"beta": 1.5})
    with pytest.raises(ConfigError, match=r"`distill.rounds`: 2.5 \(allowed: an integer"):
        load_distill_config(overrides={"rounds": 2.5})
    with pytest.raises(ConfigError, match=r"distill\.scenario_weight"):
        load_distill_config(overrides={"scenario_weight": "yes"})


@pytest.mark.parametrize("kind", ["passive", "mpc"])
def test_per_scenario_reward_scale_is_applied_per_scenario(kind):
    venv = SuiteVecEnv("smoke", n_envs=4, seed=3, duration=1.0, reward_scale=kind)
    scales = venv.scenario_reward_scale
    # The scale is 1 / the agent's mean stage cost on 4 training-length episodes of the
    # documented seeds, recomputed here independently.
    for j, spec in enumerate(venv.specs):
        seeds = [_derive_seed(3, j, 1) + i for i in range(4)]
        kw = {"duration": 1.0, "scaled": True, "preview_steps": 20, "obs_mode": "full"}
        agent = MPC.from_env(spec.make_vec(4, **kw)) if kind == "mpc" else None
        traj = rollout(spec, agent, seeds, **kw)
        assert scales[spec.name] == pytest.approx(
            1.0 / (traj.cost_tracking + traj.cost_control).mean(), rel=1e-9
        )
    assert len(set(scales.values())) == 3  # one scale per scenario, not one for all
    venv.reset()
    rng = np.random.default_rng(0)
    factor = np.array([scales[n] for n in venv.scenario_of_env], np.float32)
    for _ in range(5):
        _, rewards, _, infos = venv.step(rng.uniform(-1, 1, (4, 4)).astype(np.float32))
        cost = np.array([i["cost"] for i in infos])
        # Exactly the float32 reward times the float32 factor of the car's own scenario.
        np.testing.assert_array_equal(rewards, (-cost).astype(np.float32) * factor)


def test_init_copies_the_distilled_weights_and_names_a_mismatch(distilled):
    from stable_baselines3.common.vec_env import VecNormalize
    from taps_gym.train import _init_from, load_hyperparams, make_model, split_hyperparams

    hp, path = load_hyperparams(
        "ppo", overrides={"policy_kwargs": SMALL_NET, "n_steps": 16, "batch_size": 16}
    )
    parts = split_hyperparams("ppo", hp, str(path))
    venv = VecNormalize(SuiteVecEnv("smoke", n_envs=3, seed=0, duration=1.0))
    model = make_model(parts, venv, seed=1)
    _init_from(model, venv, distilled, "ppo")
    src = load_policy(distilled)
    for key, value in src.model.policy.state_dict().items():
        torch.testing.assert_close(model.policy.state_dict()[key], value, rtol=0, atol=0)
    np.testing.assert_array_equal(venv.obs_rms.mean, src.vec_normalize.obs_rms.mean)
    big = split_hyperparams(
        "ppo", {**hp, "policy_kwargs": "dict(net_arch=dict(pi=[32], vf=[16]))"}, str(path)
    )
    with pytest.raises(ConfigError, match="policy_kwargs"):
        _init_from(make_model(big, venv, seed=1), venv, distilled, "ppo")
    with pytest.raises(ConfigError, match="SAC"):
        _init_from(model, venv, distilled, "sac")


def test_taps_distill_cli_writes_a_run_without_evaluations(tmp_path):
    from taps_gym.cli import app
    from typer.testing import CliRunner

    out = tmp_path / "cli"
    args = [
        "distill", "--suite", "smoke", "--n-envs", "3", "--eval-seeds", "0", "--quiet", "--out", str(out),
        "-o", "expert_steps=20", "-o", "rounds=1", "-o", "round_steps=10", "-o", "epochs=1",
        "-o", "round_epochs=1", "-p", f"policy_kwargs={SMALL_NET}", "-p", "n_steps=64", "-p", "batch_size=64",
    ]  # fmt: skip
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["status"] == "done" and [h["stage"] for h in cfg["history"]] == ["bc", "dagger1"]
    assert cfg["history"][-1]["samples"] == 3 * 30 and "cost_ratio_vs_mpc" not in cfg["history"][-1]
    assert cfg["distill"]["rounds"] == 1 and cfg["distill"]["scenario_weight"] is True
    policy = load_policy(out)
    assert policy.predict(np.zeros((2, 232), np.float32))[0].shape == (2, 4)
    res = CliRunner().invoke(app, [*args, "-o", "round=2"])
    assert res.exit_code == 2 and "round" in res.output


def _init_model(distilled, venv, seed=1):
    from taps_gym.train import _init_from, load_hyperparams, make_model, split_hyperparams

    hp, path = load_hyperparams(
        "ppo", overrides={"policy_kwargs": SMALL_NET, "n_steps": 16, "batch_size": 16}
    )
    model = make_model(split_hyperparams("ppo", hp, str(path)), venv, seed=seed)
    _init_from(model, venv, distilled, "ppo")
    return model


def test_value_fit_explains_the_returns_and_keeps_the_actor_bit_identical(distilled):
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize
    from taps_gym.training.finetune import (
        explained_variance,
        fit_value_head,
        rollout_returns,
        value_parameters,
    )

    venv = VecNormalize(VecMonitor(SuiteVecEnv("smoke", n_envs=6, seed=0)), gamma=0.99)
    model = _init_model(distilled, venv)
    value_ids = {id(p) for p in value_parameters(model.policy)}
    actor = {
        name: p.detach().clone() for name, p in model.policy.named_parameters() if id(p) not in value_ids
    }
    value_before = [p.detach().clone() for p in value_parameters(model.policy)]
    assert "log_std" in actor and any(k.startswith("action_net") for k in actor)
    obs_mean = venv.obs_rms.mean.copy()

    fresh = rollout_returns(model, venv, 200)
    ev_before = explained_variance(fresh["values"].ravel(), fresh["returns"].ravel())
    history = fit_value_head(model, venv, rounds=8, steps=200, epochs=20, batch_size=256, learning_rate=3e-3)
    fresh = rollout_returns(model, venv, 200)
    ev_after = explained_variance(fresh["values"].ravel(), fresh["returns"].ravel())
    assert ev_before < 0.2, ev_before  # the untrained head explains nothing
    assert ev_after > 0.5, (ev_after, history)
    assert len(history) == 8 and history[-1]["env_steps"] == 200 * 6
    # Only the value head moved: the actor (and log_std) are bit-identical, the statistics too.
    for name, p in model.policy.named_parameters():
        if id(p) not in value_ids:
            assert torch.equal(p, actor[name]), name
    assert any(
        not torch.equal(a, b) for a, b in zip(value_parameters(model.policy), value_before, strict=True)
    )
    np.testing.assert_array_equal(venv.obs_rms.mean, obs_mean)


def test_rollout_returns_are_discounted_sums_bootstrapped_at_the_end(distilled):
    from taps_gym.training.finetune import rollout_returns

    # 5 s episodes capped at the smoke cases' 2 s: 50 steps from a reset hold no episode end.
    venv = SuiteVecEnv("smoke", n_envs=3, seed=0)
    model = _init_model(distilled, venv)
    out = rollout_returns(model, venv, 50)
    gamma = float(model.gamma)
    with torch.no_grad():
        v_last = model.policy.predict_values(torch.as_tensor(out["last_obs"])).numpy().ravel()
    expected = (gamma ** np.arange(50)) @ out["rewards"] + gamma**50 * v_last
    np.testing.assert_allclose(out["returns"][0], expected, rtol=1e-9)
    assert np.all(out["rewards"] < 0) and out["rewards"].shape == (50, 3)


def test_init_run_freezes_the_observation_statistics_and_records_the_value_fit(distilled, tmp_path):
    import pickle

    from taps_gym.train import train

    hp = {"policy_kwargs": SMALL_NET, "n_steps": 32, "batch_size": 32, "n_epochs": 1,
          "value_fit": "dict(rounds=2, steps=20, epochs=2)"}  # fmt: skip
    src = load_policy(distilled).vec_normalize.obs_rms
    out = train("ppo", "smoke", 192, seed=0, out=tmp_path / "ft", n_envs=3, hyperparams=hp,
                eval_every=192, eval_seeds=1, log=None, init=distilled)  # fmt: skip
    cfg = json.loads((out / "config.json").read_text())
    fit = cfg["value_fit"]
    assert fit["options"]["rounds"] == 2 and [h["round"] for h in fit["history"]] == [1, 2]
    with open(out / "vecnormalize.pkl", "rb") as f:
        saved = pickle.load(f)
    assert type(saved.obs_rms).__name__ == "RunningMeanStd"  # pickled as SB3's plain class
    np.testing.assert_array_equal(saved.obs_rms.mean, src.mean)
    np.testing.assert_array_equal(saved.obs_rms.var, src.var)
    assert saved.ret_rms.count > 1  # the reward statistics did update
    # Both switches off: no fit recorded, and the statistics move with the rollouts.
    out = train("ppo", "smoke", 192, seed=0, out=tmp_path / "ft-off", n_envs=3, eval_every=192,
                eval_seeds=1, log=None, init=distilled, value_fit=False,
                hyperparams={**hp, "freeze_obs_stats": False})  # fmt: skip
    assert json.loads((out / "config.json").read_text())["value_fit"] is None
    with open(out / "vecnormalize.pkl", "rb") as f:
        assert not np.array_equal(pickle.load(f).obs_rms.mean, src.mean)


def test_value_fit_options_are_checked():
    from taps_gym.training.config import split_hyperparams
    from taps_gym.training.finetune import VALUE_FIT_DEFAULTS, parse_value_fit

    assert parse_value_fit(True) == VALUE_FIT_DEFAULTS and parse_value_fit(False) is None
    assert parse_value_fit({"rounds": 3})["rounds"] == 3
    with pytest.raises(ConfigError, match=r"value_fit\.rounds"):
        parse_value_fit({"rounds": 0})
    with pytest.raises(ConfigError, match="unknown `value_fit` key `round`"):
        parse_value_fit({"round": 2})
    with pytest.raises(ConfigError, match="freeze_obs_stats"):
        split_hyperparams("ppo", {"freeze_obs_stats": "yes"})
    with pytest.raises(ConfigError, match="value_fit"):
        split_hyperparams("sac", {"value_fit": True})
    assert split_hyperparams("ppo", {"value_fit": False})["value_fit"] is None


SAC_NET = "dict(net_arch=dict(pi=[64, 64], qf=[32]))"


@pytest.fixture(scope="module")
def distilled_sac(tmp_path_factory):
    torch.set_num_threads(1)
    return distill(
        "smoke", 0, tmp_path_factory.mktemp("distill-sac") / "run", n_envs=6, eval_seeds=0, log=None, algo="sac",
        overrides={"expert_steps": 200, "rounds": 1, "round_steps": 100, "epochs": 15, "round_epochs": 8},
        hyperparams={"policy_kwargs": SAC_NET, "buffer_size": 2000},
    )  # fmt: skip


def test_sac_distillation_clones_the_expert_into_the_tanh_actor(distilled_sac):
    from taps_gym.distill import actor_mean

    policy = load_policy(distilled_sac)
    assert policy.algo == "sac" and policy.vec_normalize is not None
    cfg = json.loads((distilled_sac / "config.json").read_text())
    assert cfg["algo"] == "sac" and cfg["history"][0]["loss_last"] < 0.5 * cfg["history"][0]["loss_first"]
    venv = SuiteVecEnv("smoke", n_envs=3, seed=5)
    obs = venv.reset()
    for _ in range(20):
        obs, *_ = venv.step(np.zeros((3, 4), np.float32))
    norm = policy.vec_normalize.normalize_obs(obs)
    with torch.no_grad():
        mean = actor_mean(policy.model.policy, torch.as_tensor(norm)).numpy()
        # The deterministic SAC action is tanh of the actor's mean; SB3's predict gives the same.
        pre = policy.model.actor.mu(policy.model.actor.latent_pi(torch.as_tensor(norm))).numpy()
        _, log_std, _ = policy.model.actor.get_action_dist_params(torch.as_tensor(norm))
    np.testing.assert_allclose(mean, np.tanh(pre), atol=1e-6)
    np.testing.assert_allclose(policy.predict(obs)[0], mean, atol=1e-6)
    # The log-std output is the constant of the config (BC trains only the mean).
    np.testing.assert_allclose(log_std.numpy(), DISTILL_DEFAULTS["log_std"], atol=1e-6)
    # Within a loose factor of the expert on a case the smoke-sized BC learns (flat/step).
    spec = load_suite("smoke")["flat/step"]
    j_student = rollout(spec, policy, [0], **policy.env_options).cost.mean()
    mpc = MPC.from_env(spec.make_vec(1, **policy.env_options), horizon=20, threads=1)
    j_expert = rollout(spec, mpc, [0], **policy.env_options).cost.mean()
    assert j_student < 3.0 * j_expert, (j_student, j_expert)


def test_sac_init_freezes_the_actor_for_the_warmup_steps(distilled_sac, tmp_path):
    from taps_gym.train import train

    hp = {"policy_kwargs": SAC_NET, "buffer_size": 2000, "actor_warmup": 120}
    src = load_policy(distilled_sac).model.actor.state_dict()
    kw = dict(n_envs=6, eval_every=10**6, eval_seeds=1, log=None, init=distilled_sac,
              config=registry_rl("sac-mpc.yml"), hyperparams=hp)  # fmt: skip
    frozen = load_policy(train("sac", "smoke", 120, seed=0, out=tmp_path / "a", **kw)).model
    for key, value in src.items():
        assert torch.equal(frozen.actor.state_dict()[key], value), key
    assert any(  # ... while the critics did learn
        not torch.equal(v, load_policy(distilled_sac).model.critic.state_dict()[k])
        for k, v in frozen.critic.state_dict().items()
    )
    moved = load_policy(train("sac", "smoke", 240, seed=0, out=tmp_path / "b", **kw)).model
    assert any(not torch.equal(moved.actor.state_dict()[k], v) for k, v in src.items())


def registry_rl(name):
    from taps_gym.train import rl_dir

    return rl_dir() / name

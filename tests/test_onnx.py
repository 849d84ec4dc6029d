"""ONNX export and ``OnnxPolicy``: the exported graph equals SB3's deterministic ``predict``
(VecNormalize and action squashing inside), tract (Rust) equals onnxruntime on the same file,
bad files get named errors, and the registry runs exports (``onnx:PATH``, shipped policies
without torch, suites)."""

from __future__ import annotations

import dataclasses
import json
import shutil
import warnings

import numpy as np
import pytest
from taps_gym import extras
from taps_gym import leaderboard as lb
from taps_gym.agents import OnnxPolicy
from taps_gym.errors import ConfigError, ObservationError
from taps_gym.export import export_onnx
from taps_gym.scenarios import load_suite
from taps_gym.train import load_policy, shipped_policies

onnx = pytest.importorskip("onnx")

SHIPPED = sorted(shipped_policies())
TOL = 1e-5


@pytest.fixture(scope="module")
def exports(tmp_path_factory):
    """Fresh exports of every shipped policy: {name: (OnnxPolicy, TrainedPolicy, path)}."""
    d = tmp_path_factory.mktemp("onnx")
    out = {}
    for name in SHIPPED:
        res = export_onnx(name, d / f"{name}.onnx")
        assert res["max_abs_error"] <= TOL
        out[name] = (OnnxPolicy(res["path"]), load_policy(shipped_policies()[name]), res["path"])
    return out


def real_observations(policy, per_scenario: int) -> np.ndarray:
    """Observations from every scenario of the paper suite, driven by the policy plus noise."""
    rng = np.random.default_rng(1)
    rows = []
    for spec in load_suite("paper"):
        env = spec.make_vec(num_envs=4, **policy.env_options)
        obs, _ = env.reset(seed=[11, 12, 13, 14])
        got = 0
        while got < per_scenario:
            rows.append(obs.copy())
            got += obs.shape[0]
            act = policy.predict(obs)[0] + 0.3 * rng.standard_normal((obs.shape[0], 4)).astype(np.float32)
            obs, *_ = env.step(np.clip(act, -1, 1).astype(np.float32))
        env.close()
    return np.concatenate(rows)


@pytest.mark.parametrize("name", SHIPPED)
def test_export_matches_sb3_on_random_and_real_observations(exports, name):
    policy, sb3, _ = exports[name]
    rng = np.random.default_rng(0)
    random = rng.standard_normal((2000, policy.obs_dim)).astype(np.float32) * 3.0
    real = real_observations(policy, per_scenario=1000 // len(SHIPPED) * 3)
    obs = np.concatenate([random, real])
    assert real.shape[0] >= 2900 and obs.shape[0] * len(SHIPPED) >= 10_000
    want, _ = sb3.predict(obs, deterministic=True)
    got, _ = policy.predict(obs)
    assert got.shape == want.shape == (obs.shape[0], 4)
    err = np.abs(got - want).max()
    assert err <= TOL, f"{name}: max |ONNX - SB3| = {err}"
    # Not a trivial agreement: the actions vary and reach into the action box.
    assert want.std(axis=0).min() > 1e-3
    # The exporter's graphs run on the direct evaluator, and one observation at a time gives the
    # same bits as the batch.
    assert policy.backend == "mlp", policy.tract_reason
    for i in (0, 17, obs.shape[0] - 1):
        one, _ = policy.predict(obs[i])
        assert one.shape == (4,)
        np.testing.assert_array_equal(one, got[i])  # bit for bit, whatever the batch size


def test_vecnormalize_is_inside_the_graph(exports):
    """ppo was trained with VecNormalize: the export reads raw observations, the bare network would not."""
    policy, sb3, _ = exports["ppo"]
    assert sb3.vec_normalize is not None and policy.metadata["taps.obs_normalization"] == "vecnormalize"
    obs = real_observations(policy, per_scenario=40)
    raw_net, _ = sb3.model.predict(obs, deterministic=True)  # skipping the normalization
    got, _ = policy.predict(obs)
    want, _ = sb3.predict(obs, deterministic=True)
    assert np.abs(got - want).max() <= TOL
    assert np.abs(raw_net - want).max() > 1e-2  # the normalization matters on these observations
    # The clip of VecNormalize is in the graph too: far-out observations saturate it.
    far = np.full((3, policy.obs_dim), 1e6, dtype=np.float32)
    np.testing.assert_allclose(policy.predict(far)[0], sb3.predict(far, deterministic=True)[0], atol=TOL)


@pytest.mark.parametrize("name", SHIPPED)
def test_tract_equals_onnxruntime(exports, name):
    ort = pytest.importorskip("onnxruntime")
    policy, _, path = exports[name]
    sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    obs = np.random.default_rng(2).standard_normal((500, policy.obs_dim)).astype(np.float32) * 2
    (want,) = sess.run(["action"], {"obs": obs})
    got, _ = policy.predict(obs)
    assert np.abs(got - want).max() <= 1e-5


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_onnx_matches_its_zip(name):
    """The shipped ``policy.onnx`` is the export of the shipped zip beside it (not a stale file)."""
    path = shipped_policies()[name] / "policy.onnx"
    assert path.is_file(), f"{name}: no policy.onnx; run `taps export {name} --onnx {path}`"
    policy, sb3 = OnnxPolicy(path), load_policy(shipped_policies()[name])
    obs = np.random.default_rng(3).standard_normal((300, policy.obs_dim)).astype(np.float32)
    assert np.abs(policy.predict(obs)[0] - sb3.predict(obs, deterministic=True)[0]).max() <= TOL
    config = json.loads((shipped_policies()[name] / "config.json").read_text())
    assert policy.suites == config["suites"]
    assert policy.env_options == {k: config["env_options"][k] for k in policy.env_options}


def test_bad_files_get_named_errors(exports, tmp_path):
    _, _, path = exports["sac"]
    data = path.read_bytes()
    cut = tmp_path / "truncated.onnx"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(ConfigError, match="truncated"):
        OnnxPolicy(cut)
    with pytest.raises(ConfigError, match=r"policy file .*missing\.onnx"):
        OnnxPolicy(tmp_path / "missing.onnx")
    bare = onnx.load(str(path))
    del bare.metadata_props[:]
    onnx.save(bare, str(tmp_path / "bare.onnx"))
    with pytest.raises(ConfigError, match=r"metadata `taps\.format` is missing"):
        OnnxPolicy(tmp_path / "bare.onnx")
    policy = OnnxPolicy(path)
    with pytest.raises(ObservationError, match="232"):
        policy.predict(np.zeros(231, dtype=np.float32))
    with pytest.raises(ObservationError, match="232"):
        policy.predict(np.zeros((3, 200), dtype=np.float32))
    obs = np.zeros((2, 232), dtype=np.float32)
    obs[1, 30] = np.nan
    with pytest.raises(ObservationError, match="non-finite"):
        policy.predict(obs)


def test_export_without_its_vecnormalize_is_refused(tmp_path):
    run = tmp_path / "ppo-run"
    shutil.copytree(shipped_policies()["ppo"], run)
    (run / "vecnormalize.pkl").unlink()
    with pytest.raises(ConfigError, match="VecNormalize statistics are missing"):
        export_onnx(run, tmp_path / "x.onnx")
    assert not (tmp_path / "x.onnx").exists()


def test_registry_runs_onnx_files_and_shipped_policies_without_torch(exports, monkeypatch):
    _, _, path = exports["sac"]
    f = lb.resolve_agent(f"onnx:{path}")
    env = load_suite("smoke").scenarios[0].make_vec(num_envs=2, **f.env_options)
    assert isinstance(f.build(env), OnnxPolicy)
    assert f.suites == ["paper", "smoke"]
    with pytest.raises(ConfigError, match="no such ONNX file"):
        lb.resolve_agent("onnx:/nonexistent/policy.onnx")
    # Without torch the shipped policy runs through its policy.onnx.
    monkeypatch.setattr(extras, "available", lambda name: name != "rl")
    f = lb.resolve_agent("ppo")
    assert isinstance(f.build(env), OnnxPolicy)
    assert f.env_options == {"scaled": True, "preview_steps": 20, "obs_mode": "full"}
    env.close()


def test_agents_all_takes_only_policies_of_the_suite():
    paper, robust = lb.available_agents("paper"), lb.available_agents("robustness")
    assert "ppo-robust" not in paper and {"ppo", "sac", "ppo-mpc"} <= set(paper)
    assert "ppo-robust" in robust and not {"ppo", "sac"} & set(robust)
    assert {"passive", "lqr", "mpc"} <= set(robust)


def test_undeclared_suite_warns(monkeypatch):
    monkeypatch.setattr(extras, "available", lambda name: name != "rl")  # the ONNX path: no torch load
    suite = load_suite("smoke")
    suite = dataclasses.replace(suite, scenarios=suite.scenarios[:1])
    with pytest.warns(UserWarning, match="made for suite\\(s\\) robustness, not 'smoke'"):
        board = lb.run_leaderboard(suite, ["ppo-robust"], 1, out=None, plots=False)
    assert "Warning: agent 'ppo-robust'" in board.markdown()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        lb.run_leaderboard(suite, ["ppo"], 1, out=None, plots=False)  # declared: no warning

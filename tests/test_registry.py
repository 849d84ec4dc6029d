"""The registry (built-in names, package data, portable paths) and the extras (issue 12)."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import taps_gym
import taps_gym.agents
from path_scan import machine_paths
from taps_gym import extras, registry
from taps_gym.errors import ConfigError, MissingExtraError, UnknownNameError
from taps_gym.leaderboard import run_leaderboard
from taps_gym.scenarios import load_suite
from typer.testing import CliRunner

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = Path(taps_gym.__file__).resolve().parent


def test_builtin_data_is_package_data():
    assert registry.data_dir().resolve() == PACKAGE / "data"
    assert registry.available_suites() == ["extended", "paper", "robustness", "smoke"]
    assert registry.suite_file("paper") == registry.suites_dir() / "paper.toml"
    assert registry.hyperparameter_file("ppo").is_file()
    assert {"ppo", "sac", "ppo-robust"} <= set(registry.shipped_policies())
    assert "sac-robust" not in registry.shipped_policies()  # retired: ppo-robust replaces it
    assert registry.shipped_policy_path("ppo") == registry.policies_dir() / "ppo" / "model.zip"
    assert registry.shipped_policy_path("nope") is None
    # Nothing finds its data through the checkout any more.
    for f in PACKAGE.rglob("*.py"):
        assert "parents[2]" not in f.read_text(), f


def test_parse_agent_options():
    assert registry.parse_agent("mpc:horizon=50,speed_constraints=true,road_model=foh,x=0.5") == (
        "mpc",
        {"horizon": 50, "speed_constraints": True, "road_model": "foh", "x": 0.5},
    )
    with pytest.raises(ConfigError, match="must be key=value"):
        registry.parse_agent("mpc:horizon")


def test_resolve_agent_names_and_errors(tmp_path):
    spec = load_suite("smoke")["flat/step"]
    env = spec.make_vec(1)
    mpc = registry.resolve_agent("mpc:horizon=10", threads=1).build(env)
    assert mpc.horizon == 10
    # A default the controller does not take is left out; the name's own options win.
    lqr = registry.resolve_agent("lqr:mode=preview", threads=3, mode="frozen").build(env)
    assert lqr.mode == "preview"
    with pytest.raises(UnknownNameError, match=r"unknown agent 'dqn'; valid: passive, lqr, mpc, .*ppo"):
        registry.resolve_agent("dqn")
    with pytest.raises(ConfigError, match="no such file"):
        registry.resolve_agent(str(tmp_path / "missing.zip"))
    assert registry.available_agents()[:3] == ["passive", "lqr", "mpc"]
    assert {"ppo", "sac"} <= set(registry.available_agents())


@pytest.mark.parametrize(
    ("spelling", "on"),
    [
        ("true", True),
        ("False", False),
        ("1", True),
        ("0", False),
        ("yes", True),
        ("NO", False),
        ("on", True),
        ("off", False),
    ],
)
def test_mpc_flag_spellings_are_read_as_the_deploy_binary_reads_them(spelling, on):
    """``mpc:travel_state_constraints=no`` is off (``bool("no")`` would be on); the spellings are
    ``taps-deploy``'s (deploy/tests/controller.rs checks the same list)."""
    env = load_suite("smoke")["flat/step"].make_vec(1)
    mpc = registry.resolve_agent(f"mpc:horizon=5,travel_state_constraints={spelling}", threads=1).build(env)
    assert mpc.travel_state_constraints is on


@pytest.mark.parametrize("spelling", ["maybe", "2", "onn", "-1"])
def test_mpc_flag_typos_are_named_errors(spelling):
    env = load_suite("smoke")["flat/step"].make_vec(1)
    with pytest.raises(
        ConfigError, match=r"agent option `speed_constraints`: .* \(allowed: a bool or true, false"
    ):
        registry.resolve_agent(f"mpc:speed_constraints={spelling}", threads=1).build(env)


def test_portable_paths_round_trip(tmp_path, monkeypatch):
    paper = registry.suite_file("paper")
    assert registry.portable_path(paper) == "suites/paper.toml"
    assert registry.portable_path(registry.hyperparameter_file("sac")) == "rl/sac.yml"
    monkeypatch.chdir(tmp_path)
    (tmp_path / "mine").mkdir()
    own = tmp_path / "mine" / "s.toml"
    own.write_text(paper.read_text())
    assert registry.portable_path(own) == "mine/s.toml"
    # What results record loads back from any folder, as the built-in file.
    back = load_suite("suites/paper.toml")
    assert back.path == paper and [s.key for s in back] == [s.key for s in load_suite("paper")]
    assert registry.from_portable("rl/ppo.yml") == registry.hyperparameter_file("ppo")
    assert registry.command_line(["/some/where/bin/taps", "eval", "a b"]) == "taps eval 'a b'"


def test_no_machine_paths_in_package_data_or_fresh_results(tmp_path):
    needles = [str(ROOT), str(Path.home()), str(tmp_path)]
    assert machine_paths([registry.data_dir()], needles) == []
    out = tmp_path / "results"
    run_leaderboard(load_suite("smoke"), ["lqr"], 1, out, plots=True)
    prov = json.loads((out / "leaderboard.json").read_text())["provenance"]
    assert prov["suite_path"] == "suites/smoke.toml"
    assert machine_paths([out], needles) == []


def test_path_scan_finds_paths(tmp_path):
    (tmp_path / "a.json").write_text('{"p": "/work/main/x.toml", "q": "rl/ppo.yml"}')
    import zipfile

    with zipfile.ZipFile(tmp_path / "m.zip", "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("data", "saved from /home/someone/run")
    hits = machine_paths([tmp_path])
    assert len(hits) == 2 and any("/work/main" in h for h in hits) and any("m.zip!data" in h for h in hits)


def test_eval_takes_registry_names_like_the_leaderboard():
    """`taps eval ppo mpc` scores what `taps leaderboard --agents ppo,mpc` scores."""
    from taps_gym.cli import app

    res = CliRunner().invoke(
        app, ["eval", "ppo", "mpc:horizon=10", "--suite", "smoke", "--seeds", "1", "--json", "eval.json"]
    )
    assert res.exit_code == 0, res.output
    got = json.loads(Path("eval.json").read_text())["results"]
    Path("eval.json").unlink()
    board = run_leaderboard(load_suite("smoke"), ["ppo", "mpc:horizon=10"], [0], None, plots=False)
    ppo_label = next(k for k in got["flat/step"] if k.startswith("ppo"))
    labels = {"ppo": ppo_label, "mpc:horizon=10": "mpc:horizon=10", "passive": "passive_J"}
    assert len(board.rows) == 9
    for row in board.rows:
        assert got[row.scenario][labels[row.agent]] == pytest.approx(row.J_mean, rel=1e-12), row.agent


def test_missing_extra_error(monkeypatch):
    e = MissingExtraError("`taps train`", "rl")
    assert str(e) == "`taps train` needs the rl extra: pip install 'taps-gym[rl]'"
    assert isinstance(e, ImportError) and isinstance(e, taps_gym.TapsError)
    monkeypatch.setitem(sys.modules, "cantools", None)  # as if the deploy extra were not installed
    assert not extras.available("deploy")
    with pytest.raises(MissingExtraError, match=r"^x needs the deploy extra"), extras.requires("deploy", "x"):
        import cantools  # noqa: F401

    with pytest.raises(ImportError) as info, extras.requires("rl", "x"):
        import some_unrelated_module  # noqa: F401
    assert not isinstance(info.value, MissingExtraError)


# A fresh interpreter where the rl and deploy extras are not importable.
NO_EXTRAS = textwrap.dedent(
    """
    import sys
    for m in ("torch", "stable_baselines3", "tensorboard", "can", "cantools", "yaml"):
        sys.modules[m] = None
    """
)


def _run_without_extras(code: str, tmp_path: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", NO_EXTRAS + textwrap.dedent(code)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=600,
    )


def test_core_works_without_the_extras(tmp_path):
    res = _run_without_extras(
        """
        import gymnasium as gym, taps_gym
        from taps_gym import extras, registry
        from taps_gym.leaderboard import run_leaderboard
        from taps_gym.scenarios import load_suite
        assert not extras.available("rl") and not extras.available("deploy")
        gym.make("taps_gym/FullCar-v0").reset(seed=0)
        b = run_leaderboard(load_suite("smoke"), ["passive", "lqr", "mpc"], 1, None, plots=False)
        print(len(b.rows), ",".join(registry.available_agents()))
        try:
            import taps_gym.sb3
        except ImportError as e:
            print(type(e).__name__, e)
        assert "torch" not in sys.modules or sys.modules["torch"] is None
        """,
        tmp_path,
    )
    assert res.returncode == 0, res.stderr
    first, err = res.stdout.strip().splitlines()
    rows, agents = first.split()
    assert rows == "9"
    onnx = hasattr(taps_gym.agents, "OnnxPolicy")
    expected = ["passive", "lqr", "mpc"] + [
        n for n, d in registry.shipped_policies().items() if onnx and (d / "policy.onnx").is_file()
    ]
    assert agents.split(",") == expected
    assert err.startswith("MissingExtraError") and "needs the rl extra: pip install 'taps-gym[rl]'" in err


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            ["train", "--algo", "ppo", "--suite", "smoke"],
            "`taps train` needs the rl extra: pip install 'taps-gym[rl]'",
        ),
        (
            ["deploy", "--agent", "lqr"],
            "`taps deploy` needs the deploy extra: pip install 'taps-gym[deploy]'",
        ),
        (["sim-car"], "`taps sim-car` needs the deploy extra: pip install 'taps-gym[deploy]'"),
        (["replay", "x.mcap"], "`taps replay` needs the deploy extra: pip install 'taps-gym[deploy]'"),
    ],
)
def test_missing_extra_is_one_line_and_exit_2(argv, message, tmp_path):
    res = _run_without_extras(
        f"""
        sys.argv = ["taps", *{argv!r}]
        from taps_gym.cli import main
        main()
        """,
        tmp_path,
    )
    out = (res.stdout + res.stderr).strip()
    assert res.returncode == 2, out
    assert out == f"error: {message}"


def test_shipped_policy_without_torch_or_onnx_names_the_extra(tmp_path):
    if hasattr(taps_gym.agents, "OnnxPolicy") and (registry.policies_dir() / "ppo" / "policy.onnx").is_file():
        pytest.skip("ppo runs through ONNX without torch")
    res = _run_without_extras(
        """
        sys.argv = ["taps", "eval", "ppo", "--suite", "smoke", "--seeds", "1"]
        from taps_gym.cli import main
        main()
        """,
        tmp_path,
    )
    out = (res.stdout + res.stderr).strip()
    assert res.returncode == 2 and "Traceback" not in out, out
    assert out == "error: the shipped policy 'ppo' needs the rl extra: pip install 'taps-gym[rl]'"


# --------------------------------------------------------------------------- the wheel's two builds


def test_editable_install_runs_the_local_build():
    from taps_gym import _native

    assert taps_gym.CORE_BUILD == "local" == _native.BUILD
    assert not (PACKAGE / "_v3").exists()


def test_cpu_flags_decide_the_v3_build(monkeypatch, tmp_path):
    from taps_gym import _native

    flags = "fpu sse2 avx avx2 bmi1 bmi2 f16c fma abm movbe xsave sse4_2"
    real_read = Path.read_text

    def fake(self, *a, **k):
        return (
            f"processor\t: 0\nflags\t\t: {fake.flags}\n"
            if str(self) == "/proc/cpuinfo"
            else real_read(self, *a, **k)
        )

    monkeypatch.setattr(Path, "read_text", fake)
    monkeypatch.setattr(_native.platform, "machine", lambda: "x86_64")
    monkeypatch.setattr(_native.sys, "platform", "linux")
    fake.flags = flags
    assert _native.cpu_has_v3()
    fake.flags = flags.replace(" fma", "")  # an AVX2 CPU without FMA cannot run v3 code
    assert not _native.cpu_has_v3()


def test_wheel_member_added_with_a_valid_record(tmp_path):
    import base64
    import hashlib
    import importlib.util
    import zipfile

    spec = importlib.util.spec_from_file_location("wheel_script", ROOT / "scripts" / "wheel.py")
    wheel_script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(wheel_script)
    whl = tmp_path / "x-0.1-cp310-abi3-linux_x86_64.whl"
    with zipfile.ZipFile(whl, "w") as z:
        z.writestr("x/__init__.py", "A = 1\n")
        z.writestr("x-0.1.dist-info/RECORD", "x/__init__.py,sha256=bad,6\nx-0.1.dist-info/RECORD,,\n")
    wheel_script.add_member(whl, "x/_v3/_core.abi3.so", b"\x7fELF fake")
    with zipfile.ZipFile(whl) as z:
        rows = [r.split(",") for r in z.read("x-0.1.dist-info/RECORD").decode().splitlines()]
        assert sorted(r[0] for r in rows) == sorted(z.namelist())
        for name, digest, size in rows:
            if name.endswith("RECORD"):
                assert digest == size == ""
                continue
            data = z.read(name)
            want = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()
            assert digest == f"sha256={want}" and int(size) == len(data), name

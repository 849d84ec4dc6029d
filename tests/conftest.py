"""Shared helpers of the taps_gym test-suite.

Everything here is independent of the package's own numerics: the reference
model, the analytic roads and the discretization are rebuilt in plain NumPy /
SciPy from docs/design.md §2–3 so the tests cross-check the Rust core rather than
re-use it.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
import taps_gym
from hypothesis import settings
from taps_gym import FullCarEnv

# The gate's Hypothesis draw is fixed (as make test's proptest seed), so a run passes or fails on
# the code; HYPOTHESIS_PROFILE=explore draws anew each run to look for what the fixed draw misses.
settings.register_profile("gate", derandomize=True)
settings.register_profile("explore", derandomize=False)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "gate"))

ENV_ID = "taps_gym/FullCar-v0"
ROOT = Path(__file__).resolve().parents[1]

# Default cost weights of docs/design.md §6.
Q_DEFAULT = np.diag([4e4, 0.04, 4e4, 0.04, 4e4, 0.04])
R_DEFAULT = 100.0 * np.eye(4)

NX, NU, NW, NY = 22, 4, 4, 6

# The clairvoyant bounds the tests compute are cached in a folder of this run, never in the
# user's ~/.cache (a test must not read what another run or build wrote).
os.environ["TAPS_CACHE_DIR"] = tempfile.mkdtemp(prefix="taps-test-cache-")
# State indices (docs/design.md §2, eq. 7).
Z, ZD, TH, THD, PH, PHD = range(6)
ZW, ZWD, UP, UPD = 6, 10, 14, 18


# --------------------------------------------------------------------------- model


def numpy_model(p: dict[str, float]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Continuous A, B, D, C built from docs/design.md §2 eqs. 1–6, independent of the Rust code.

    Written in matrix form (geometry matrix, force matrix, mass matrix) rather
    than corner by corner, so it shares no structure with the implementation.
    """
    a, b = p["a"], p["b"]
    lever = np.array([-a, -a, b, b])  # l_i
    side = np.array([p["b_f"] / 2, -p["b_f"] / 2, p["b_r"] / 2, -p["b_r"] / 2])  # s_i
    geometry = np.column_stack([np.ones(4), lever, side])  # z_b = G @ [z, θ, φ]

    # Selection matrices: positions and velocities of the body, wheels and actuators.
    def sel(idx: Sequence[int]) -> np.ndarray:
        s = np.zeros((len(idx), NX))
        s[np.arange(len(idx)), idx] = 1.0
        return s

    body_pos, body_vel = sel([Z, TH, PH]), sel([ZD, THD, PHD])
    wheel_pos, wheel_vel = sel(range(ZW, ZW + 4)), sel(range(ZWD, ZWD + 4))
    act_pos, act_vel = sel(range(UP, UP + 4)), sel(range(UPD, UPD + 4))

    # F = k_s (z_w − z_b + u') + c_s (ż_w − ż_b + u̇'): a 4 × NX force matrix.
    force = p["k_s"] * (wheel_pos - geometry @ body_pos + act_pos) + p["c_s"] * (
        wheel_vel - geometry @ body_vel + act_vel
    )
    mass = np.diag([p["m_b"], p["i_p"], p["i_r"]])
    body_acc = np.linalg.solve(mass, geometry.T @ force)  # [z̈, θ̈, φ̈]
    wheel_acc = (-force - p["k_t"] * wheel_pos) / p["m_w"]
    wc, zeta = p["omega_c"], p["zeta"]
    act_acc = -(wc**2) * act_pos - 2 * zeta * wc * act_vel

    A = np.zeros((NX, NX))
    A[[Z, TH, PH]] = body_vel
    A[[ZD, THD, PHD]] = body_acc
    A[ZW : ZW + 4] = wheel_vel
    A[ZWD : ZWD + 4] = wheel_acc
    A[UP : UP + 4] = act_vel
    A[UPD : UPD + 4] = act_acc

    B = np.zeros((NX, NU))
    B[UPD : UPD + 4] = wc**2 * np.eye(4)
    D = np.zeros((NX, NW))
    D[ZWD : ZWD + 4] = p["k_t"] / p["m_w"] * np.eye(4)

    C = np.zeros((NY, NX))
    C[0, Z] = C[2, TH] = C[4, PH] = 1.0
    C[[1, 3, 5]] = body_acc
    return A, B, D, C


def zoh(A: np.ndarray, B: np.ndarray, D: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ad, Bd, Dd from the exponential of the augmented matrix [[A, B, D], [0, 0, 0]]·dt (eq. 10)."""
    n, m, q = A.shape[0], B.shape[1], D.shape[1]
    M = np.zeros((n + m + q, n + m + q))
    M[:n, :n], M[:n, n : n + m], M[:n, n + m :] = A, B, D
    E = scipy.linalg.expm(M * dt)
    return E[:n, :n], E[:n, n : n + m], E[:n, n + m :]


def foh_gamma1(A: np.ndarray, D: np.ndarray, dt: float) -> np.ndarray:
    """Γ₁: block (0, 2) of expm([[A, D, 0], [0, 0, I/dt], [0, 0, 0]]·dt)."""
    n, q = A.shape[0], D.shape[1]
    M = np.zeros((n + 2 * q, n + 2 * q))
    M[:n, :n], M[:n, n : n + q] = A, D
    M[n : n + q, n + q :] = np.eye(q) / dt
    return scipy.linalg.expm(M * dt)[:n, n + q :]


def assert_rel_close(got: np.ndarray, want: np.ndarray, rtol: float, what: str = "") -> None:
    """Max-norm relative agreement: ``max|got − want| <= rtol · max|want|``."""
    got, want = np.asarray(got), np.asarray(want)
    assert got.shape == want.shape, f"{what}: shape {got.shape} != {want.shape}"
    scale = max(np.abs(want).max(), np.finfo(float).tiny)
    err = np.abs(got - want).max() / scale
    assert err <= rtol, f"{what}: relative error {err:.3e} > {rtol:.1e}"


# --------------------------------------------------------------------------- roads


def sine_front(x: np.ndarray | float, amplitude: float = 0.05, wavelength: float = 0.75) -> np.ndarray:
    """The paper's sine track: ``amplitude·sin(2πx/wavelength)`` for x ≥ 0, flat before."""
    x = np.asarray(x, dtype=np.float64)
    return np.where(x >= 0.0, amplitude * np.sin(2 * np.pi * x / wavelength), 0.0)


def contact_road(
    front: Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]], k: int, dx: float, delay: int
) -> np.ndarray:
    """Heights [FL, FR, RL, RR] at step k: the front at x = k·dx, the rear delayed by ``delay`` steps."""
    fl, fr = front(np.asarray(k * dx))
    rl, rr = front(np.asarray((k - delay) * dx))
    return np.array([fl, fr, rl, rr], dtype=np.float64)


def sine_tracks(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    h = sine_front(x)
    return h, h


def rear_delay_steps(env: FullCarEnv) -> int:
    p = env.params
    delay = (p["a"] + p["b"]) / (p["speed"] * env.dt)
    assert abs(delay - round(delay)) < 1e-9, "the tests assume a whole-sample rear delay"
    return round(delay)


def signal_after(proc: subprocess.Popen, sig: int, delay: float, timeout: float = 30) -> str:
    """Sends ``sig`` to ``proc`` after ``delay`` seconds; returns its output once it exits
    (killed if it outlives ``timeout``)."""
    try:
        time.sleep(delay)
        proc.send_signal(sig)
        out, _ = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
    return out or ""


def run_with_unwritable_stdout(args: Sequence[str], stdout: str, timeout: float = 120) -> tuple[int, str]:
    """Runs ``args`` with stdout on ``/dev/full`` or (``"closed pipe"``) a pipe whose reader
    closes before the first line; returns the exit code and stderr."""
    if stdout == "/dev/full":
        with open("/dev/full", "w") as full:
            run = subprocess.run(list(args), stdout=full, stderr=subprocess.PIPE, text=True, timeout=timeout)
        return run.returncode, run.stderr
    proc = subprocess.Popen(list(args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()
    return proc.wait(timeout=timeout), proc.stderr.read()


def write_profile(path: Path, rows: np.ndarray, header: bool = True) -> Path:
    """Writes an ``x,left,right`` CSV profile."""
    lines = ["x,left,right"] if header else []
    lines += [f"{x!r},{left!r},{right!r}" for x, left, right in np.asarray(rows, dtype=float).tolist()]
    path.write_text("\n".join(lines) + "\n")
    return path


# --------------------------------------------------------------------------- checkers


# Warnings the env checkers may emit for this env: an unbounded observation Box is by design.
ACCEPTABLE_WARNINGS = (
    re.compile(r"Box observation space (minimum|maximum) value is (-)?infinity"),
    re.compile(r"probably too (low|high)"),
)


@contextmanager
def only_acceptable_warnings() -> Iterator[list[warnings.WarningMessage]]:
    """Records every warning and fails on any that is not in ``ACCEPTABLE_WARNINGS``."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        yield caught
    bad = [str(w.message) for w in caught if not any(p.search(str(w.message)) for p in ACCEPTABLE_WARNINGS)]
    assert not bad, f"unexpected warnings: {bad}"


# --------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="session")
def binary() -> Path:
    """This checkout's `taps-deploy` as `make test-rust` builds it (the test profile, in target/debug);
    the package finds it through ``TAPS_DEPLOY_BIN`` from here on.

    The command is make test-rust's own, so after it this is a no-op: a plain ``cargo build`` would
    build every dependency again in the dev profile (minutes of CI), and with other features."""
    if shutil.which("cargo") is None:
        pytest.skip("cargo is not installed")
    run = subprocess.run(
        ["cargo", "test", "-q", "--workspace", "--exclude", "taps-py", "--no-run"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=1800,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    path = Path(os.environ.get("CARGO_TARGET_DIR", ROOT / "target")) / "debug" / "taps-deploy"
    os.environ["TAPS_DEPLOY_BIN"] = str(path)
    from taps_gym.deploy.rust import find_binary

    assert find_binary() == path
    return path


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20240607)


@pytest.fixture
def default_params() -> dict[str, float]:
    return dict(taps_gym.linear_system(dt=0.01).params)


@pytest.fixture
def sine_env() -> FullCarEnv:
    return FullCarEnv(scenario="sine/zero", duration=3.0)


def random_actions(rng: np.random.Generator, shape: tuple[int, ...], scale: float = 1.0) -> np.ndarray:
    return rng.uniform(-scale, scale, size=shape).astype(np.float32)

"""The reference agents (docs/design.md §7): Passive, LQR and MPC.

Every numerical claim is checked against an independent computation: SciPy's
DARE solver, a NumPy KKT solve of the optimal steady state, OSQP on the QP the
MPC exports, an explicit active-set KKT solve, and the closed-form unconstrained
minimizer. The plant is the Rust simulator; with ``road_hold="zoh"`` it is the
agents' own model (eq. 9), so closed-loop limits can be compared exactly.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import osqp
import pytest
import scipy.linalg
import scipy.sparse as sp
import taps_gym
from conftest import NU, NX, Q_DEFAULT, R_DEFAULT, UP, UPD
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from taps_gym import FullCarEnv, FullCarVectorEnv
from taps_gym.agents import LQR, MPC, Passive, solve_dare
from taps_gym.errors import ConfigError, NumericalError, ObservationError
from taps_gym.rollout import rollout
from taps_gym.scenarios import load_suite

TRAVEL = 0.25  # m: the default actuator travel limit, the action unit
V_MAX = 0.3  # m/s: the vehicle preset's actuator speed limit

# A reference step that is already active at t = 0, small enough that no constraint binds.
SMALL_STEP = {"t_step": 0.0, "z": 0.01, "theta": 0.01, "phi": 0.01}
# A step the actuators cannot follow: the box binds from the first step.
BIG_STEP = {"z": 0.3, "t_step": 0.0}


# --------------------------------------------------------------------------- independent references


def state_weight(c: np.ndarray, qy: np.ndarray = Q_DEFAULT) -> np.ndarray:
    """``Cᵀ Q_y C``, exactly symmetric."""
    q = c.T @ qy @ c
    return 0.5 * (q + q.T)


def optimal_steady_state(
    system: taps_gym.LinearSystem, y_d: np.ndarray, w: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``argmin eᵀQe + uᵀRu  s.t.  x = Ad x + Bd u + Dd w``, ``e = y_d − Cx``, by its KKT system."""
    ad, bd, dd, c = system.Ad, system.Bd, system.Dd, system.Cd
    n, m = NX, NU
    kkt = np.zeros((2 * n + m, 2 * n + m))
    kkt[:n, :n] = 2 * c.T @ Q_DEFAULT @ c
    kkt[n : n + m, n : n + m] = 2 * R_DEFAULT
    kkt[:n, n + m :] = (np.eye(n) - ad).T
    kkt[n : n + m, n + m :] = -bd.T
    kkt[n + m :, :n] = np.eye(n) - ad
    kkt[n + m :, n : n + m] = -bd
    rhs = np.concatenate([2 * c.T @ Q_DEFAULT @ y_d, np.zeros(m), dd @ w])
    sol = np.linalg.solve(kkt, rhs)
    return sol[:n], sol[n : n + m]


def osqp_solve(qp: dict[str, np.ndarray]) -> np.ndarray:
    """OSQP, tightly converged and polished, on ``min ½UᵀHU + qᵀU s.t. AU ≤ b``."""
    solver = osqp.OSQP()
    solver.setup(
        sp.csc_matrix(np.triu(qp["H"])),
        qp["q"],
        sp.csc_matrix(qp["A"]),
        np.full(qp["b"].size, -np.inf),
        qp["b"],
        eps_abs=1e-10,
        eps_rel=1e-10,
        polishing=True,
        max_iter=1_000_000,
        verbose=False,
    )
    res = solver.solve(raise_error=True)
    assert res.info.status == "solved", res.info.status
    return np.asarray(res.x)


def active_set_solution(qp: dict[str, np.ndarray], guess: np.ndarray) -> np.ndarray:
    """The exact minimizer on the active set of ``guess``, checked to satisfy every KKT condition."""
    h, q, a, b = qp["H"], qp["q"], qp["A"], qp["b"]
    active = a @ guess - b > -1e-8
    aa = a[active]
    n, k = q.size, aa.shape[0]
    kkt = np.block([[h, aa.T], [aa, np.zeros((k, k))]])
    sol = np.linalg.lstsq(kkt, np.concatenate([-q, b[active]]), rcond=None)[0]
    u, lam = sol[:n], sol[n:]
    assert np.all(lam >= -1e-8 * max(1.0, np.abs(lam).max())), "active set: a negative multiplier"
    assert np.all(a @ u - b <= 1e-9), "active set: infeasible"
    return u


def objective(qp: dict[str, np.ndarray], u: np.ndarray) -> float:
    return float(0.5 * u @ qp["H"] @ u + qp["q"] @ u)


def rel_err(got: np.ndarray, want: np.ndarray) -> float:
    return float(np.abs(np.asarray(got) - want).max() / np.abs(want).max())


@pytest.fixture(scope="module")
def long_horizon() -> dict[str, object]:
    """MPC with N = 300 and the LQRs of the same model and layout (preview_steps = 300)."""
    sim_options = {"preview_steps": 300}
    return {
        "mpc": MPC.from_spec("flat/step", agent_options={"horizon": 300}, **sim_options),
        "frozen": LQR.from_spec("flat/step", **sim_options),
        "preview": LQR.from_spec("flat/step", agent_options={"mode": "preview"}, **sim_options),
    }


# --------------------------------------------------------------------------- DARE


def test_dare_matches_scipy_on_the_taps_model():
    system = taps_gym.model.linear_system(dt=0.01)
    q = state_weight(system.Cd)
    want = scipy.linalg.solve_discrete_are(system.Ad, system.Bd, q, R_DEFAULT)
    got = solve_dare(system.Ad, system.Bd, q, R_DEFAULT)
    assert rel_err(got["P"], want) <= 1e-9
    k = np.linalg.solve(R_DEFAULT + system.Bd.T @ want @ system.Bd, system.Bd.T @ want @ system.Ad)
    assert rel_err(got["K"], k) <= 1e-9
    assert got["residual"] <= 1e-10

    env = FullCarEnv("single-side/zero")
    riccati = LQR.from_env(env).riccati()
    assert rel_err(riccati["P"], want) <= 1e-9
    assert rel_err(riccati["K"], k) <= 1e-9


@st.composite
def stabilizable_systems(draw):
    n = draw(st.integers(2, 6))
    m = draw(st.integers(1, 3))
    unit = st.floats(-1.0, 1.0, allow_nan=False, width=64)
    a = draw(arrays(np.float64, (n, n), elements=unit))
    rho = np.abs(np.linalg.eigvals(a)).max()
    assume(rho > 1e-3)
    a = a * (draw(st.floats(0.3, 1.3)) / rho)
    b = draw(arrays(np.float64, (n, m), elements=unit))
    assume(np.linalg.svd(b, compute_uv=False).min() > 1e-2)  # full column rank
    mq = draw(arrays(np.float64, (n, n), elements=unit))
    q = mq.T @ mq + 1e-3 * np.eye(n)
    r = np.diag(draw(arrays(np.float64, (m,), elements=st.floats(1e-2, 1e2))))
    # Stabilizable (PBH): [A − λI, B] has full row rank at every eigenvalue with |λ| >= 1.
    for lam in np.linalg.eigvals(a):
        if abs(lam) >= 1.0 - 1e-9:
            pbh = np.hstack([a - lam * np.eye(n), b])
            assume(np.linalg.svd(pbh, compute_uv=False).min() > 1e-3)
    return a, b, q, r


@pytest.mark.filterwarnings("ignore:invalid value encountered in cast:RuntimeWarning")  # scipy on odd draws
# Derandomized: a random run once drew a nearly uncontrollable B (entries 3e-7) where the two
# solvers differ by 3.7e-9, which is conditioning, not a defect; CI must not depend on the draw.
@settings(
    max_examples=30, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.filter_too_much]
)
@given(stabilizable_systems())
def test_dare_matches_scipy_on_random_stabilizable_systems(system):
    a, b, q, r = system
    try:
        want = scipy.linalg.solve_discrete_are(a, b, q, r)
    except (np.linalg.LinAlgError, ValueError):
        assume(False)
    assume(np.isfinite(want).all() and np.linalg.cond(want) < 1e8)
    # scipy itself can return garbage on near-degenerate draws (e.g. denormal entries): keep only
    # draws where its answer satisfies the Riccati equation, so the reference is trustworthy.
    btp = b.T @ want
    resid = a.T @ want @ a - want - a.T @ want @ b @ np.linalg.solve(r + btp @ b, btp @ a) + q
    assume(np.abs(resid).max() <= 1e-9 * max(1.0, np.abs(want).max()))
    got = solve_dare(a, b, q, r)
    assert rel_err(got["P"], want) <= 1e-9
    assert np.allclose(got["P"], got["P"].T, rtol=0, atol=1e-12 * np.abs(want).max())
    a_cl = a - b @ got["K"]
    assert np.abs(np.linalg.eigvals(a_cl)).max() < 1.0
    assert got["spectral_radius"] == pytest.approx(np.abs(np.linalg.eigvals(a_cl)).max(), rel=1e-8)


@pytest.mark.parametrize(
    "a, b",
    [
        # An unstable mode B cannot reach.
        (np.diag([1.5, 0.5]), np.array([[0.0], [1.0]])),
        # Two unstable modes and a single input that reaches only one of them.
        (np.array([[1.2, 0.0, 0.0], [0.0, 1.1, 0.0], [0.0, 0.0, 0.3]]), np.array([[1.0], [0.0], [1.0]])),
    ],
)
def test_unstabilizable_pair_raises_numerical_error(a, b):
    with pytest.raises(NumericalError, match=r"stabiliz|converge"):
        solve_dare(a, b, np.eye(a.shape[0]), np.eye(b.shape[1]))


def test_dare_rejects_a_non_positive_definite_r():
    with pytest.raises(ConfigError, match="`r`"):
        solve_dare(np.eye(2) * 0.5, np.ones((2, 1)), np.eye(2), np.zeros((1, 1)))


# --------------------------------------------------------------------------- LQR


def test_lqr_closed_loop_is_stable():
    env = FullCarEnv("single-side/zero")
    system = env.linear_system()
    riccati = LQR.from_env(env).riccati()
    rho = np.abs(np.linalg.eigvals(system.Ad - system.Bd @ riccati["K"])).max()
    assert rho < 1.0
    assert riccati["spectral_radius"] == pytest.approx(rho, rel=1e-9)


def _constant_profile(tmp_path, left: float, right: float) -> str:
    path = tmp_path / "level.csv"
    path.write_text(f"x,left,right\n-20,{left},{right}\n200,{left},{right}\n")
    return str(path)


@pytest.mark.parametrize("case", ["flat/step", "flat/custom", "profile/step"])
def test_lqr_converges_to_the_optimal_steady_state(case, tmp_path):
    duration = 10.0
    options: dict[str, object] = {"road_hold": "zoh", "duration": duration}
    if case == "flat/step":
        options["reference_options"] = {"t_step": 0.5}
    elif case == "flat/custom":
        rows = int(duration / 0.01) + 50
        options["reference_options"] = {"positions": np.tile([0.02, -0.03, 0.05], (rows, 1))}
    else:  # a level road 2 cm up on the left, 1 cm down on the right: the road term D w
        options["road_options"] = {"path": _constant_profile(tmp_path, 0.02, -0.01)}
        options["reference_options"] = {"t_step": 0.0}
    env = FullCarEnv(case, **options)
    lqr = LQR.from_env(env)
    obs, _ = env.reset(seed=0)
    info: dict = {}
    for _ in range(env.max_episode_steps):
        action, _ = lqr.predict(obs)
        obs, _, _, truncated, info = env.step(action)
    assert truncated
    y_d, w = np.asarray(info["reference"]), np.asarray(info["road"])
    assert np.abs(y_d[[0, 2, 4]]).min() > 0.0  # a non-trivial target
    x_s, u_s = optimal_steady_state(env.linear_system(), y_d, w)
    assert np.abs(env.state - x_s).max() <= 1e-6
    assert np.abs(np.asarray(info["u"]) - u_s).max() <= 1e-6
    # And it is a steady state: the body is still.
    assert np.abs(env.state[[1, 3, 5]]).max() <= 1e-6


def test_lqr_preview_mode_equals_frozen_mode_for_constant_signals(long_horizon):
    env = FullCarEnv("flat/step", preview_steps=300, reference_options=SMALL_STEP)
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(5)
    for _ in range(8):
        obs, *_ = env.step(rng.uniform(-0.3, 0.3, 4).astype(np.float32))
    frozen, _ = long_horizon["frozen"].predict(obs)
    preview, _ = long_horizon["preview"].predict(obs)
    assert np.abs(frozen).max() > 1e-2
    assert np.abs(preview - frozen).max() <= 1e-6


def lqr_action_reference(env: FullCarEnv, obs: np.ndarray, steps: int) -> np.ndarray:
    """The LQR action written out from eqs. 20–22 in NumPy, with SciPy's P.

    ``steps = 0``: frozen, eq. 22's b(k+1) as ``b = (I − A_clᵀ)⁻¹(−CᵀQ y_d + A_clᵀ P D w)`` at
    row 1 (y_d(k+1), w(k+1)); otherwise b
    starts from that fixed point at row S and runs ``b_j = A_clᵀ(P D w_j + b_{j+1}) − CᵀQ y_d(j)``
    down to row 1, and ``u = −K x − G (P D w_0 + b_1)``, ``G = (R + BᵀPB)⁻¹Bᵀ``.
    """
    system, layout = env.linear_system(), env.obs_layout
    ad, bd, dd, c = system.Ad, system.Bd, system.Dd, system.Cd
    p = scipy.linalg.solve_discrete_are(ad, bd, state_weight(c), R_DEFAULT)
    g = np.linalg.solve(R_DEFAULT + bd.T @ p @ bd, bd.T)
    k = g @ p @ ad
    a_cl = ad - bd @ k
    ctq = c.T @ Q_DEFAULT
    x = layout["state"].take(obs).ravel().astype(np.float64)
    y_d = layout["reference"].take(obs).astype(np.float64)
    w = layout["road"].take(obs).astype(np.float64)

    def fixed_point(row: int) -> np.ndarray:
        return np.linalg.solve(np.eye(NX) - a_cl.T, -ctq @ y_d[row] + a_cl.T @ p @ dd @ w[row])

    if steps == 0:
        b_next = fixed_point(1)
    else:
        b_next = fixed_point(steps)
        for j in range(steps - 1, 0, -1):
            b_next = a_cl.T @ (p @ dd @ w[j] + b_next) - ctq @ y_d[j]
    return (-k @ x - g @ (p @ dd @ w[0] + b_next)) / TRAVEL


@pytest.mark.parametrize("steps", [0, 1, 2, 7, 20])
def test_lqr_action_matches_the_equations(steps):
    env = FullCarEnv(
        "sine/sine",
        road_options={"amplitude": 0.01},
        reference_options={"z": 0.01, "theta": 0.01, "phi": 0.02},
    )
    obs, _ = env.reset(seed=0)
    for _ in range(53):
        obs, *_ = env.step(np.full(4, 0.05, np.float32))
    zoh = {"road_model": "zoh"}  # the reference above is eq. 9's model
    lqr = (
        LQR.from_env(env, **zoh)
        if steps == 0
        else LQR.from_env(env, mode="preview", preview_steps=steps, **zoh)
    )
    want = lqr_action_reference(env, obs, steps)
    assert np.abs(want).max() > 1e-2
    assert np.abs(lqr.predict(obs)[0] - want).max() <= 1e-6


# --------------------------------------------------------------------------- MPC against LQR


def test_mpc_long_horizon_first_move_equals_lqr(long_horizon):
    mpc, lqr = long_horizon["mpc"], long_horizon["frozen"]
    env = FullCarEnv("flat/step", preview_steps=300, reference_options=SMALL_STEP)
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(11)
    for _ in range(4):
        for _ in range(5):
            obs, *_ = env.step(rng.uniform(-0.3, 0.3, 4).astype(np.float32))
        got, _ = mpc.predict(obs)
        want, _ = lqr.predict(obs)
        assert mpc.last_status() == ["unconstrained"]
        assert np.abs(want).max() > 1e-2
        # The unclipped first move, in action units, against the LQR action.
        assert np.abs(mpc.last_plan()[0] / TRAVEL - want).max() <= 1e-6
        assert np.abs(got - want).max() <= 1e-6


def test_mpc_long_horizon_equals_preview_lqr_on_time_varying_signals(long_horizon):
    """Beyond the design's check: with a sine road and a sine reference, MPC (N = 300) and the
    preview LQR (eq. 20 over 300 rows) solve the same infinite-horizon problem."""
    mpc, preview, frozen = long_horizon["mpc"], long_horizon["preview"], long_horizon["frozen"]
    env = FullCarEnv(
        "sine/sine",
        preview_steps=300,
        road_options={"amplitude": 0.01},
        reference_options={"z": 0.01, "theta": 0.01, "phi": 0.02},
    )
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(2)
    for _ in range(3):
        for _ in range(37):
            action, _ = preview.predict(obs)
            noise = rng.uniform(-0.1, 0.1, 4).astype(np.float32)
            obs, *_ = env.step(np.clip(action + noise, -1, 1))
        want, _ = preview.predict(obs)
        mpc.predict(obs)
        assert mpc.last_status() == ["unconstrained"]
        assert np.abs(mpc.last_plan()[0] / TRAVEL - want).max() <= 1e-6
        # The preview matters here: the frozen LQR is far off.
        assert np.abs(frozen.predict(obs)[0] - want).max() > 1e-3


# --------------------------------------------------------------------------- MPC against OSQP


def test_mpc_unconstrained_matches_osqp_and_the_closed_form():
    env = FullCarEnv("single-side/zero")
    mpc = MPC.from_env(env)
    obs, _ = env.reset(seed=0)
    for _ in range(60):  # onto the bumps
        action, _ = mpc.predict(obs)
        obs, *_ = env.step(action)
    action, _ = mpc.predict(obs)
    assert mpc.last_status() == ["unconstrained"]
    plan = mpc.last_plan().ravel()
    assert np.abs(plan).max() > 1e-2 * TRAVEL

    qp = mpc.qp(obs)
    n = 4 * mpc.horizon
    assert qp["H"].shape == (n, n) and qp["q"].shape == (n,) and qp["A"].shape[1] == n
    assert np.array_equal(qp["H"], qp["H"].T)
    closed_form = -np.linalg.solve(qp["H"], qp["q"])
    assert np.all(qp["A"] @ closed_form < qp["b"])  # no constraint active
    assert np.abs(plan - closed_form).max() / TRAVEL <= 1e-9
    u = osqp_solve(qp)
    assert np.abs(plan - u).max() / TRAVEL <= 1e-6
    assert np.abs(action - u[:4] / TRAVEL).max() <= 1e-6


def test_mpc_constrained_matches_osqp():
    env = FullCarEnv("flat/step", reference_options=BIG_STEP)
    mpc = MPC.from_env(env)
    obs, _ = env.reset(seed=0)
    action, _ = mpc.predict(obs)
    assert mpc.last_status() == ["solved"]
    qp = mpc.qp(obs)
    closed_form = -np.linalg.solve(qp["H"], qp["q"])
    assert np.any(qp["A"] @ closed_form > qp["b"] + 1e-3)  # the constraints do bind

    u = osqp_solve(qp)
    exact = active_set_solution(qp, u)
    assert np.abs(u - exact).max() / TRAVEL <= 1e-7  # OSQP polished is the exact optimum
    plan = mpc.last_plan().ravel()
    assert np.all(qp["A"] @ plan <= qp["b"] + 1e-9)
    assert objective(qp, plan) - objective(qp, exact) <= 1e-8 * abs(objective(qp, exact))
    assert np.abs(plan[:4] - exact[:4]).max() / TRAVEL <= 1e-6
    assert np.abs(plan - exact).max() / TRAVEL <= 1e-6
    assert np.abs(action - np.clip(exact[:4] / TRAVEL, -1, 1)).max() <= 1e-6


def test_mpc_constrained_solution_is_accurate_to_1e6():
    env = FullCarEnv("flat/step", reference_options=BIG_STEP)
    mpc = MPC.from_env(env)
    obs, _ = env.reset(seed=0)
    worst = 0.0
    for k in range(40):
        action, _ = mpc.predict(obs)
        if k % 5 == 0:
            assert mpc.last_status() == ["solved"]
            # clarabel runs at tol 1e-12 (agents/src/mpc.rs): the plan matches OSQP polished at 1e-10.
            exact = osqp_solve(mpc.qp(obs))
            worst = max(worst, np.abs(mpc.last_plan().ravel() - exact).max() / TRAVEL)
        obs, *_ = env.step(action)
    assert worst <= 1e-6, f"MPC plan differs from the exact QP solution by {worst:.2e} (action units)"


# --------------------------------------------------------------------------- constraints


BIG_VEHICLE_STEP = {"z": 0.1, "theta": 0.2, "phi": 0.3, "t_step": 0.5}


def _run(env, agent) -> dict[str, float]:
    obs, _ = env.reset(seed=0)
    out = {"speed": 0, "travel": 0, "clipped": 0, "up": 0.0, "upd": 0.0, "action": 0.0, "plan": 0.0}
    for _ in range(env.max_episode_steps):
        action, _ = agent.predict(obs)
        obs, _, _, _, info = env.step(action)
        x = env.state
        out["speed"] += info["saturated_speed"]
        out["travel"] += info["saturated_travel"]
        out["clipped"] += info["clipped"]
        out["up"] = max(out["up"], np.abs(x[UP : UP + 4]).max())
        out["upd"] = max(out["upd"], np.abs(x[UPD : UPD + 4]).max())
        out["action"] = max(out["action"], np.abs(action).max())
        if isinstance(agent, MPC):
            out["plan"] = max(out["plan"], np.abs(agent.last_plan()).max())
    return out


def test_mpc_state_constraints_keep_the_actuators_within_their_limits():
    def make():
        return FullCarEnv("flat/step", preset="vehicle", duration=3.0, reference_options=BIG_VEHICLE_STEP)

    # The scenario does hit the limits: the LQR drives the actuators into saturation.
    lqr_env = make()
    assert lqr_env.params["speed_limit"] == pytest.approx(V_MAX)
    lqr = _run(lqr_env, LQR.from_env(lqr_env))
    assert lqr["speed"] > 0

    env = make()
    mpc = MPC.from_env(env, speed_constraints=True, travel_state_constraints=True)
    got = _run(env, mpc)
    stats = mpc.stats()
    assert stats["solved"] > 0 and stats["fallbacks"] == 0
    assert got["speed"] == 0 and got["travel"] == 0
    assert got["up"] <= TRAVEL
    assert got["upd"] <= V_MAX
    assert got["upd"] > 0.9 * V_MAX  # the limit is actually used


def test_box_only_mpc_respects_the_action_box():
    env = FullCarEnv("flat/step", duration=2.0, reference_options=BIG_STEP)
    mpc = MPC.from_env(env)
    got = _run(env, mpc)
    assert mpc.stats()["solved"] > 0
    assert got["action"] <= 1.0
    assert got["action"] > 0.99  # the box binds
    assert got["clipped"] == 0
    assert got["plan"] <= TRAVEL * (1 + 1e-6)


# --------------------------------------------------------------------------- batches


def _mixed_batch(n: int = 16) -> tuple[FullCarVectorEnv, np.ndarray]:
    """Rows of a vector env where some hit the QP and some take the unconstrained shortcut:
    even rows from before the reference step (t = 0.61 s), odd rows from after it (t = 1.21 s)."""
    env = FullCarVectorEnv(n, "single-side/step")
    obs, _ = env.reset(seed=list(range(n)))
    lqr = LQR.from_env(env)
    rng = np.random.default_rng(3)
    snaps = {}
    for k in range(121):
        action, _ = lqr.predict(obs)
        noise = rng.uniform(-0.3, 0.3, (n, 4)).astype(np.float32)
        obs, *_ = env.step(np.clip(action + noise, -1, 1))
        snaps[k] = obs
    return env, np.where((np.arange(n) % 2 == 0)[:, None], snaps[60], snaps[120])


def test_batch_predict_equals_row_predict():
    env, obs = _mixed_batch()
    lqr = LQR.from_env(env)
    batch, _ = lqr.predict(obs)
    rows = np.stack([lqr.predict(o)[0] for o in obs])
    assert batch.shape == (16, 4) and batch.dtype == np.float32
    assert np.array_equal(batch, rows)

    mpc_batch, mpc_row = MPC.from_env(env), MPC.from_env(env)
    batch, _ = mpc_batch.predict(obs)
    statuses = mpc_batch.last_status()
    assert {"solved", "unconstrained"} <= set(statuses)
    for i, o in enumerate(obs):
        row, _ = mpc_row.predict(o)
        assert mpc_row.last_status()[0] == statuses[i]
        assert np.abs(batch[i] - row).max() <= 1e-9
        assert np.abs(mpc_batch.last_plan(i) - mpc_row.last_plan(0)).max() <= 1e-9


def test_mpc_batch_results_do_not_depend_on_threads():
    env, obs = _mixed_batch()
    one, _ = MPC.from_env(env, threads=1).predict(obs)
    two, _ = MPC.from_env(env, threads=2).predict(obs)
    default, _ = MPC.from_env(env).predict(obs)
    assert np.array_equal(one, two) and np.array_equal(one, default)


def test_mpc_stats_count_every_row():
    env, obs = _mixed_batch()
    mpc = MPC.from_env(env)
    for _ in range(3):
        mpc.predict(obs)
    s = mpc.stats()
    assert s["steps"] == 3 * 16
    assert s["unconstrained"] + s["solved"] + s["fallbacks"] == s["steps"]
    assert s["solved"] > 0 and s["iterations"] >= s["solved"]
    assert len(mpc.last_status()) == 16


def test_scaled_observations_give_the_same_actions():
    scaled, plain = FullCarEnv("sine/zero", scaled=True), FullCarEnv("sine/zero")
    obs_s, _ = scaled.reset(seed=1)
    obs_p, _ = plain.reset(seed=1)
    for _ in range(30):
        obs_s, *_ = scaled.step(np.full(4, 0.1, np.float32))
        obs_p, *_ = plain.step(np.full(4, 0.1, np.float32))
    assert not np.allclose(obs_s, obs_p)
    for cls in (LQR, MPC):
        a_s, _ = cls.from_env(scaled).predict(obs_s)
        a_p, _ = cls.from_env(plain).predict(obs_p)
        assert np.abs(a_p).max() > 1e-2
        assert np.abs(a_s - a_p).max() <= 1e-6, cls.__name__


# --------------------------------------------------------------------------- errors


def _bad(obs: np.ndarray, kind: str) -> np.ndarray:
    if kind == "short":
        return obs[:-1]
    if kind == "long":
        return np.concatenate([obs, [0.0]]).astype(np.float32)
    if kind == "3d":
        return obs.reshape(1, 1, -1)
    out = np.stack([obs, obs]).copy()
    out[1, {"nan": 30, "inf": 5, "-inf": out.shape[1] - 1}[kind]] = {
        "nan": np.nan,
        "inf": np.inf,
        "-inf": -np.inf,
    }[kind]
    return out


@pytest.mark.parametrize("agent", [Passive, LQR, MPC])
@pytest.mark.parametrize("kind", ["short", "long", "3d", "nan", "inf", "-inf"])
def test_bad_observations_raise(agent, kind):
    env = FullCarEnv("single-side/zero")
    obs, _ = env.reset(seed=0)
    a = agent.from_env(env)
    match = "non-finite" if "inf" in kind or kind == "nan" else "wrong shape"
    with pytest.raises(ObservationError, match=match):
        a.predict(_bad(obs, kind))
    if kind in ("nan", "inf", "-inf"):
        with pytest.raises(ObservationError, match="non-finite"):
            a.predict(_bad(obs, kind)[1])
    # A good observation still works afterwards.
    assert a.predict(obs)[0].shape == (4,)


def test_mpc_horizon_longer_than_the_preview_raises():
    env = FullCarEnv("single-side/zero", preview_steps=20)
    with pytest.raises((ObservationError, ConfigError), match="preview"):
        MPC.from_env(env, horizon=21)
    with pytest.raises((ObservationError, ConfigError), match="preview"):
        LQR.from_env(env, mode="preview", preview_steps=21)
    assert MPC.from_env(env, horizon=20).horizon == 20


@pytest.mark.parametrize("agent", [LQR, MPC])
def test_model_based_agents_reject_sensor_mode(agent):
    env = FullCarEnv("single-side/zero", obs_mode="sensor")
    with pytest.raises(ObservationError, match=r"`state` block.*full observation mode"):
        agent.from_env(env)
    with pytest.raises(ObservationError, match=r"`state` block"):
        agent.from_spec("single-side/zero", obs_mode="sensor")


def test_passive_works_in_sensor_mode():
    env = FullCarEnv("single-side/zero", obs_mode="sensor", duration=0.5)
    passive = Passive.from_env(env)
    obs, _ = env.reset(seed=0)
    assert "state" not in env.obs_layout and obs.shape == (passive.obs_dim,)
    for _ in range(env.max_episode_steps):
        action, state = passive.predict(obs, state="kept")
        assert state == "kept"
        assert np.array_equal(action, np.zeros(4, np.float32))
        obs, *_ = env.step(action)
    batch, _ = passive.predict(np.stack([obs, obs]))
    assert batch.shape == (2, 4) and not batch.any()


def test_agents_need_a_taps_env():
    with pytest.raises(ConfigError, match="not a taps_gym environment"):
        LQR.from_env(gym.make("CartPole-v1"))


# --------------------------------------------------------------------------- closed-loop cost


@pytest.mark.parametrize("name", ["single-side/zero", "sine/zero", "iso-c/zero"])
def test_lqr_and_mpc_beat_passive_and_mpc_beats_lqr(name):
    spec = load_suite("paper")[name]
    seeds = [0, 1]
    cost = {"passive": rollout(spec, None, seeds=seeds).cost.mean()}
    for cls in (LQR, MPC):
        cost[cls.name] = rollout(spec, cls.from_env(spec.make_vec(1)), seeds=seeds).cost.mean()
    assert cost["lqr"] < 0.5 * cost["passive"], cost
    assert cost["mpc"] < cost["lqr"], cost


# --------------------------------------------------------------------------- wrappers


def test_agents_work_through_gym_make_wrappers():
    wrapped = gym.wrappers.RecordEpisodeStatistics(
        gym.make("taps_gym/FullCar-v0", scenario="sine/zero", duration=1.0)
    )
    bare = FullCarEnv("sine/zero", duration=1.0)
    agents = [(cls.from_env(wrapped), cls.from_env(bare)) for cls in (Passive, LQR, MPC)]
    obs, _ = wrapped.reset(seed=4)
    obs_bare, _ = bare.reset(seed=4)
    for k in range(40):
        acts = [(w.predict(obs)[0], b.predict(obs_bare)[0]) for w, b in agents]
        for aw, ab in acts:
            assert np.array_equal(aw, ab), k
        obs, *_ = wrapped.step(acts[2][0])
        obs_bare, *_ = bare.step(acts[2][1])
    assert np.abs(acts[2][0]).max() > 0

    vec = gym.make_vec("taps_gym/FullCar-v0", num_envs=3, vectorization_mode="vector_entry_point")
    obs, _ = vec.reset(seed=0)
    for cls in (Passive, LQR, MPC):
        assert cls.from_env(vec).predict(obs)[0].shape == (3, 4)

    from stable_baselines3.common.vec_env import VecMonitor
    from taps_gym.sb3 import TapsVecEnv

    sb3 = VecMonitor(TapsVecEnv(2, "sine/zero"))
    obs = sb3.reset()
    actions, _ = MPC.from_env(sb3).predict(obs)
    assert actions.shape == (2, 4)
    sb3.step(actions)


def test_frozen_lqr_follows_eq_22_on_flat_step():
    """u(k) takes b(k+1), built from y_d(k+1): the LQR reacts one sample before the step."""
    env = FullCarEnv("flat/step")
    obs, _ = env.reset(seed=0)
    lqr = LQR.from_env(env)
    step_k = round(1.0 / 0.01)  # the reference steps at t = 1 s
    worst, scale = 0.0, 0.0
    for k in range(step_k + 60):
        u = np.asarray(lqr._inner.control(obs))
        want = lqr_action_reference(env, obs, 0) * TRAVEL
        worst = max(worst, float(np.abs(u - want).max()))
        scale = max(scale, float(np.abs(want).max()))
        if k < step_k - 1:
            assert np.all(u == 0.0), (k, u)  # nothing to track yet: y_d(k+1) = 0
        elif k == step_k - 1:
            assert np.abs(u).max() > 1e-3, u  # y_d(k+1) is the step: eq. 22 acts now
        obs, *_ = env.step(lqr.predict(obs)[0])
    assert scale > 1e-2
    assert worst <= 1e-9 * scale, (worst, scale)

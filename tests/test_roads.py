"""Custom references and measured road profiles (docs/design.md §3, §4)."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import rear_delay_steps, write_profile
from taps_gym import FullCarEnv, FullCarVectorEnv

PREVIEW = 20


# --------------------------------------------------------------------------- custom reference


def custom_positions(n: int, dt: float = 0.01) -> np.ndarray:
    t = np.arange(n) * dt
    return np.column_stack([0.02 * np.sin(3 * t), 0.05 * t**2, -0.03 + 0.01 * t])


def test_custom_reference_shows_up_in_the_preview():
    pos = custom_positions(60)
    env = FullCarEnv(scenario="flat/custom", duration=0.8, reference_options={"positions": pos})
    assert env.scenario == "flat/custom"
    block = env.obs_layout["reference"]
    obs, _ = env.reset(seed=0)
    for k in range(45):
        ref = block.take(obs)
        rows = np.minimum(np.arange(k, k + PREVIEW + 1), len(pos) - 1)  # held at the last row
        np.testing.assert_allclose(ref[:, [0, 2, 4]], pos[rows].astype(np.float32), rtol=0, atol=1e-8)
        obs, *_ = env.step(np.zeros(4, np.float32))


def test_custom_reference_accelerations_default_to_second_differences():
    dt = 0.01
    pos = custom_positions(40, dt)
    env = FullCarEnv(scenario="flat/custom", duration=0.3, reference_options={"positions": pos})
    obs, _ = env.reset(seed=0)
    acc = env.obs_layout["reference"].take(obs)[:, [1, 3, 5]]
    fd = (pos[2:] - 2 * pos[1:-1] + pos[:-2]) / dt**2
    np.testing.assert_allclose(acc[1:PREVIEW], fd[: PREVIEW - 1], rtol=1e-4, atol=1e-6)


def test_custom_reference_with_explicit_accelerations():
    pos = custom_positions(30)
    acc = np.tile([1.0, -2.0, 3.0], (30, 1))
    env = FullCarEnv(
        scenario="flat/custom",
        duration=0.2,
        reference_options={"positions": pos, "accelerations": acc},
    )
    obs, _ = env.reset(seed=0)
    ref = env.obs_layout["reference"].take(obs)
    np.testing.assert_array_equal(ref[:, [1, 3, 5]], np.tile(np.float32([1.0, -2.0, 3.0]), (PREVIEW + 1, 1)))
    _, _, _, _, info = env.step(np.zeros(4, np.float32))
    np.testing.assert_allclose(info["reference"], [pos[1, 0], 1.0, pos[1, 1], -2.0, pos[1, 2], 3.0])


def test_custom_reference_enters_the_reward():
    pos = np.tile([0.01, 0.0, 0.0], (20, 1))
    env = FullCarEnv(scenario="flat/custom", duration=0.1, reference_options={"positions": pos})
    env.reset(seed=0)
    _, reward, _, _, info = env.step(np.zeros(4, np.float32))
    # At rest on a flat road, the tracking error is the reference itself: e = [0.01, 0, ...].
    assert info["cost_tracking"] == pytest.approx(4e4 * 0.01**2, rel=1e-9)
    assert reward == pytest.approx(-4.0, rel=1e-9)


# --------------------------------------------------------------------------- profile roads


def interp_tracks(rows: np.ndarray):
    def front(x):
        x = np.asarray(x, dtype=float)
        return np.interp(x, rows[:, 0], rows[:, 1]), np.interp(x, rows[:, 0], rows[:, 2])

    return front


PROFILE = np.array(
    [
        [0.0, 0.0, 0.0],
        [0.3, 0.02, -0.01],
        [0.55, 0.035, 0.0],
        [1.0, -0.03, 0.02],
        [1.7, 0.04, 0.0],
        [2.2, 0.0, 0.01],
        [4.0, 0.01, -0.02],
    ]
)


def road_rows(env: FullCarEnv, rows: np.ndarray, k: int) -> np.ndarray:
    """The expected road preview at step k: linear interpolation, rear delayed by L/v."""
    front = interp_tracks(rows)
    dx = env.params["speed"] * env.dt
    delay = rear_delay_steps(env)
    ks = np.arange(k, k + PREVIEW + 1)
    fl, fr = front(ks * dx)
    rl, rr = front((ks - delay) * dx)
    return np.column_stack([fl, fr, rl, rr])


def test_profile_road_is_the_linear_interpolation(tmp_path):
    path = write_profile(tmp_path / "profile.csv", PROFILE)
    env = FullCarEnv(scenario="profile/zero", duration=3.0, road_options={"path": str(path)})
    assert env.scenario == "profile/zero"
    block = env.obs_layout["road"]
    obs, _ = env.reset(seed=0)
    for k in range(250):
        road = block.take(obs)
        want = road_rows(env, PROFILE, k)
        # Front wheels always; rear wheels once they are on the profile (x >= 0).
        np.testing.assert_allclose(road[:, :2], want[:, :2].astype(np.float32), rtol=0, atol=1e-7, err_msg=k)
        on_profile = np.arange(k, k + PREVIEW + 1) >= rear_delay_steps(env)
        np.testing.assert_allclose(
            road[on_profile, 2:], want[on_profile, 2:].astype(np.float32), rtol=0, atol=1e-7, err_msg=k
        )
        obs, _, _, _, info = env.step(np.zeros(4, np.float32))
        np.testing.assert_allclose(info["road"][:2], road_rows(env, PROFILE, k + 1)[0, :2], atol=1e-12)


def test_profile_holds_the_end_values(tmp_path):
    rows = np.array([[0.0, 0.0, 0.0], [0.1, 0.03, -0.02]])
    path = write_profile(tmp_path / "short.csv", rows)
    env = FullCarEnv(scenario="profile/zero", duration=2.0, road_options={"path": str(path)})
    obs, _ = env.reset(seed=0)
    for _ in range(30):
        obs, *_ = env.step(np.zeros(4, np.float32))
    front = env.obs_layout["road"].take(obs)[:, :2]
    np.testing.assert_allclose(front, np.tile(np.float32([0.03, -0.02]), (PREVIEW + 1, 1)), atol=1e-8)


def test_profile_csv_header_and_comments_are_accepted(tmp_path):
    path = tmp_path / "commented.csv"
    path.write_text("# measured on the test track\nx,left,right\n0,0,0  # start\n\n2,0.2,-0.2\n")
    env = FullCarEnv(scenario="profile/zero", duration=1.0, road_options={"path": str(path)})
    obs, _ = env.reset(seed=0)
    for _ in range(99):
        obs, *_ = env.step(np.zeros(4, np.float32))
    # Step 99 sees x = 0.99 .. 1.19 m: heights 0.1·x on the left, −0.1·x on the right.
    x = (99 + np.arange(PREVIEW + 1)) * 0.01
    road = env.obs_layout["road"].take(obs)
    np.testing.assert_allclose(road[:, 0], 0.1 * x, atol=1e-7)
    np.testing.assert_allclose(road[:, 1], -0.1 * x, atol=1e-7)


def test_profile_rear_wheels_follow_the_profile_behind_the_start(tmp_path):
    # A profile that covers the ground under the rear axle at reset (x = −L = −1.3 m): a level
    # road 5 cm up everywhere. The rear wheels must see 5 cm from the first step, like the front.
    rows = np.array([[-3.0, 0.05, 0.05], [0.0, 0.05, 0.05], [5.0, 0.05, 0.05]])
    path = write_profile(tmp_path / "level.csv", rows)
    env = FullCarEnv(scenario="profile/zero", duration=2.0, road_options={"path": str(path)})
    obs, _ = env.reset(seed=0)
    road = env.obs_layout["road"].take(obs)
    np.testing.assert_allclose(road, road_rows(env, rows, 0).astype(np.float32), atol=1e-7)
    # Level ground everywhere: the static equilibrium has no pitch.
    assert abs(env.state[2]) < 1e-9


# --------------------------------------------------------------------------- analytic and ISO roads


def front_history(scenario: str, steps: int, num_envs: int = 1, **options) -> np.ndarray:
    """Road heights (steps + 1, num_envs, 4) at the contact points, read from the preview's first row."""
    env = FullCarVectorEnv(
        num_envs=num_envs, scenario=scenario, duration=steps * 0.01 + 1.0, preview_steps=0, **options
    )
    obs, _ = env.reset(seed=1)
    block = env.obs_layout["road"]
    rows = [block.take(obs)[:, 0]]
    zero = np.zeros((num_envs, 4), np.float32)
    for _ in range(steps):
        obs, *_ = env.step(zero)
        rows.append(block.take(obs)[:, 0])
    return np.stack(rows).astype(np.float64)


def test_single_side_road_is_left_only():
    road = front_history("single-side/zero", 300)[:, 0]
    x = np.arange(301) * 0.01
    np.testing.assert_allclose(road[:, 0], 0.05 * (1 - np.cos(2 * np.pi * x / 0.75)), atol=1e-7)
    np.testing.assert_array_equal(road[:, 1], 0.0)
    np.testing.assert_array_equal(road[:, 3], 0.0)
    np.testing.assert_allclose(road[130:, 2], road[:-130, 0], atol=0)
    assert road[:, 0].max() == pytest.approx(0.1, abs=1e-4)


def test_sine_road_options():
    road = front_history("sine/zero", 200, road_options={"amplitude": 0.02, "wavelength": 1.5})[:, 0]
    x = np.arange(201) * 0.01
    np.testing.assert_allclose(road[:, 0], 0.02 * np.sin(2 * np.pi * x / 1.5), atol=1e-7)


@pytest.mark.parametrize(
    ("scenario", "options", "height", "position", "length", "mask"),
    [
        ("bump/zero", {}, 0.05, 2.0, 0.5, (1, 1)),
        (
            "pothole/zero",
            {"tracks": "left", "height": -0.03, "position": 0.5, "length": 0.4},
            -0.03,
            0.5,
            0.4,
            (1, 0),
        ),
    ],
)
def test_bump_and_pothole(scenario, options, height, position, length, mask):
    road = front_history(scenario, 300, road_options=options)[:, 0]
    x = np.arange(301) * 0.01
    inside = (x >= position) & (x <= position + length)
    h = np.where(inside, height * 0.5 * (1 - np.cos(2 * np.pi * (x - position) / length)), 0.0)
    np.testing.assert_allclose(road[:, 0], mask[0] * h, atol=1e-7)
    np.testing.assert_allclose(road[:, 1], mask[1] * h, atol=1e-7)


# ISO 8608 class bounds of Gq(n0) at n0 = 0.1 m⁻¹, m³: the geometric mean of class A is 16e-6,
# and each class is 4× the one before; a class spans a factor 2 either side of its mean.
ISO_GQ = {"a": 16e-6, "b": 64e-6, "c": 256e-6, "d": 1024e-6}


@pytest.mark.parametrize("cls", sorted(ISO_GQ))
def test_iso_road_psd_is_inside_its_class(cls):
    from scipy.signal import welch

    road = front_history(f"iso-{cls}/zero", 6000, num_envs=32)[:, :, 0]  # 60 m per car at 1 m/s
    f, psd = welch(road.T, fs=100.0, nperseg=2048, axis=-1)  # fs: samples per metre
    psd = psd.mean(axis=0)
    band = (f > 0.05) & (f < 2.0)
    # Fit Gq(n0) of G(n) = Gq(n0)·(n/n0)^-2 over the band below the 2.83 m⁻¹ low-pass.
    gq = np.exp(np.mean(np.log(psd[band] * (f[band] / 0.1) ** 2)))
    assert ISO_GQ[cls] / 2 < gq < ISO_GQ[cls] * 2, f"Gq(n0) = {gq:.3e} outside class {cls.upper()}"
    # Above the low-pass the spectrum falls well below the n^-2 line.
    high = (f > 5.0) & (f < 10.0)
    assert np.mean(psd[high] * (f[high] / 0.1) ** 2) < 0.05 * gq


def test_iso_c_rms_and_tracks():
    road = front_history("iso-c/zero", 6000, num_envs=16)
    sigma = road[500:, :, 0].std()
    assert 0.014 < sigma < 0.025, sigma  # docs/design.md §3: σ ≈ 0.019 m for class C
    np.testing.assert_array_equal(road[:, :, 0], road[:, :, 1])  # identical tracks by default
    np.testing.assert_array_equal(road[130:, :, 2], road[:-130, :, 0])  # the rear follows the front
    assert not np.array_equal(road[:, 0, 0], road[:, 1, 0])  # every car has its own road
    independent = front_history("iso-c/zero", 500, road_options={"independent_tracks": True})[:, 0]
    assert not np.array_equal(independent[:, 0], independent[:, 1])
    corr = np.corrcoef(independent[:, 0], independent[:, 1])[0, 1]
    assert abs(corr) < 0.99

"""A small software renderer: the body attitude as an RGB image, for videos and SB3.

Two panels, drawn with numpy only: a front view (roll, heave; the left and right
road under the front wheels) and a side view (pitch, heave; front and rear road).
Displacements are exaggerated 5x so centimetre motions are visible.
"""

from __future__ import annotations

import numpy as np

HEIGHT, WIDTH = 160, 320
EXAGGERATE = 5.0
PX_PER_M = 90.0


def _line(
    img: np.ndarray, x0: float, y0: float, x1: float, y1: float, color: tuple[int, int, int], width: int = 2
):
    n = int(max(abs(x1 - x0), abs(y1 - y0))) + 1
    xs = np.linspace(x0, x1, n)
    ys = np.linspace(y0, y1, n)
    for dx in range(-(width // 2), width - width // 2):
        for dy in range(-(width // 2), width - width // 2):
            xi = np.clip(np.round(xs + dx).astype(int), 0, img.shape[1] - 1)
            yi = np.clip(np.round(ys + dy).astype(int), 0, img.shape[0] - 1)
            img[yi, xi] = color


def _panel(img, x_off, half_span, angle, z, road_a, road_b, wheels_a, wheels_b):
    """One view: a body bar of half length ``half_span`` (m) at ``angle`` and heave ``z``, two wheels and road."""
    cx, cy = x_off + WIDTH // 4, HEIGHT // 2

    def px(x_m: float, z_m: float) -> tuple[float, float]:
        return cx + x_m * PX_PER_M, cy - EXAGGERATE * z_m * PX_PER_M

    ground = HEIGHT * 0.85
    for side, road, wheel in ((-1, road_a, wheels_a), (1, road_b, wheels_b)):
        gx, _ = px(side * half_span, 0.0)
        gy = ground - EXAGGERATE * road * PX_PER_M
        _line(img, gx - 18, gy, gx + 18, gy, (90, 90, 90), 3)
        wy = ground - 12 - EXAGGERATE * wheel * PX_PER_M
        _line(img, gx - 6, wy, gx + 6, wy, (40, 40, 40), 8)
    x0, y0 = px(-half_span * np.cos(angle), z - half_span * np.sin(angle))
    x1, y1 = px(half_span * np.cos(angle), z + half_span * np.sin(angle))
    _line(img, x0, y0 - 20, x1, y1 - 20, (30, 90, 200), 6)


def render_attitude(state: np.ndarray, road: np.ndarray, params: dict) -> np.ndarray:
    """An ``(HEIGHT, WIDTH, 3)`` uint8 image of a car in state ``state`` on road heights ``road``."""
    img = np.full((HEIGHT, WIDTH, 3), 245, dtype=np.uint8)
    z, theta, phi = float(state[0]), float(state[2]), float(state[4])
    zw = state[6:10]
    # Front view: left on the left, φ > 0 lifts the left side (drawn as a positive slope to the left).
    _panel(img, 0, params["b_f"] / 2, -phi, z, road[0], road[1], zw[0], zw[1])
    # Side view: front on the left, θ > 0 lowers the front.
    _panel(img, WIDTH // 2, (params["a"] + params["b"]) / 2, theta, z, road[0], road[2], zw[0], zw[2])
    img[:, WIDTH // 2 - 1 : WIDTH // 2 + 1] = 200
    return img

"""One place that turns env keyword arguments into the Rust simulator.

The single env, the vector env and the SB3 adapter all build their simulator
here, so they accept the same options with the same validation.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from taps_gym import _core
from taps_gym.errors import ConfigError

STAT = dict(_core.STAT)


@dataclass(frozen=True)
class Block:
    """One named block of the observation: ``obs[start:stop]`` reshaped to ``shape``."""

    name: str
    start: int
    stop: int
    shape: tuple[int, int]
    columns: tuple[str, ...]
    units: tuple[str, ...]
    scale: np.ndarray

    @property
    def slice(self) -> slice:
        return slice(self.start, self.stop)

    def take(self, obs: np.ndarray) -> np.ndarray:
        """The block of one observation ``(obs_dim,)`` or a batch ``(N, obs_dim)``, reshaped."""
        part = obs[..., self.start : self.stop]
        return part.reshape((*obs.shape[:-1], *self.shape))


@dataclass(frozen=True)
class ObsLayout:
    """Where each quantity sits in the flat observation, with units and nominal scales."""

    mode: str
    preview_steps: int
    scaled: bool
    blocks: dict[str, Block]
    dim: int

    def __getitem__(self, name: str) -> Block:
        try:
            return self.blocks[name]
        except KeyError:
            raise KeyError(f"observation has no block {name!r}; it has {list(self.blocks)}") from None

    def __contains__(self, name: object) -> bool:
        return name in self.blocks

    def scales(self) -> np.ndarray:
        """Nominal scale of every entry (``scaled=True`` observations were divided by these)."""
        out = np.ones(self.dim)
        for b in self.blocks.values():
            out[b.slice] = np.tile(b.scale, b.shape[0])
        return out

    def unscale(self, obs: np.ndarray) -> np.ndarray:
        """Observation(s) in SI units, whatever ``scaled`` was."""
        obs = np.asarray(obs, dtype=np.float64)
        return obs * self.scales() if self.scaled else obs


def build_sim(
    scenario: str,
    num_envs: int,
    *,
    autoreset: str,
    dt: float = 0.01,
    duration: float | None = None,
    road_hold: str = "foh",
    obs_mode: str = "full",
    preview_steps: int = 20,
    scaled: bool = False,
    q: Any = None,
    r: Any = None,
    preset: str = "default",
    params: dict[str, float | None] | None = None,
    road_options: dict[str, Any] | None = None,
    reference_options: dict[str, Any] | None = None,
    threads: int | None = None,
    randomize: dict[str, tuple[str, float, float]] | None = None,
    plant: str = "linear",
    plant_options: dict[str, Any] | None = None,
) -> _core.Sim:
    """Validate the options and build the Rust simulator (errors name the field and range)."""
    if not isinstance(scenario, str):
        raise ConfigError(f"`scenario` must be a string like 'iso-c/zero', got {type(scenario).__name__}")
    if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)):
        raise ConfigError(f"invalid value for `num_envs`: {num_envs!r} (allowed: an integer >= 1)")
    if isinstance(preview_steps, bool) or not isinstance(preview_steps, (int, np.integer)):
        raise ConfigError(f"invalid value for `preview_steps`: {preview_steps!r} (allowed: an integer >= 0)")
    if reference_options and "positions" in reference_options:
        reference_options = dict(reference_options)
        for key in ("positions", "accelerations"):
            if key in reference_options:
                reference_options[key] = np.asarray(reference_options[key], dtype=np.float64).tolist()
    return _core.Sim(
        scenario,
        int(num_envs),
        dt=float(dt),
        duration=None if duration is None else float(duration),
        road_hold=road_hold,
        obs_mode=obs_mode,
        preview_steps=int(preview_steps),
        scaled=bool(scaled),
        q=None if q is None else [float(v) for v in np.ravel(q)],
        r=None if r is None else [float(v) for v in np.ravel(r)],
        preset=preset,
        params=params,
        road_options=road_options,
        reference_options=reference_options,
        autoreset=autoreset,
        threads=threads,
        randomize=None if not randomize else {k: _distribution(k, v) for k, v in randomize.items()},
        plant=plant,
        plant_options=plant_options,
    )


def _distribution(name: str, spec: Any) -> tuple[str, float, float]:
    """``("uniform" | "scale", low, high)`` from a tuple, list or TOML array."""
    if isinstance(spec, (list, tuple)) and len(spec) == 3:
        kind, low, high = spec
        try:
            return str(kind), float(low), float(high)
        except (TypeError, ValueError):
            pass
    raise ConfigError(
        f'invalid value for `randomize.{name}`: {spec!r} (allowed: ("uniform" | "scale", low, high))'
    )


def layout_of(sim: _core.Sim, scaled: bool) -> ObsLayout:
    """The :class:`ObsLayout` of a simulator."""
    blocks = {}
    for b in sim.layout():
        blocks[b["name"]] = Block(
            name=b["name"],
            start=b["start"],
            stop=b["stop"],
            shape=tuple(b["shape"]),
            columns=tuple(b["columns"]),
            units=tuple(b["units"]),
            scale=np.asarray(b["scale"]),
        )
    mode = "full" if "state" in blocks else "sensor"
    preview = blocks["reference"].shape[0] - 1
    return ObsLayout(mode=mode, preview_steps=preview, scaled=scaled, blocks=blocks, dim=sim.obs_dim)


def info_from_stats(stats: np.ndarray) -> dict[str, Any]:
    """The info dict of one car (``stats`` is its row) or of a batch (``stats`` is N × stat_n).

    Values are views into ``stats``: pass a fresh array, never a reused buffer.
    """
    s = STAT
    if stats.ndim == 1:
        # Plain slices and Python scalars: the single-env hot path.
        info: dict[str, Any] = {
            "y": stats[_Y],
            "reference": stats[_REF],
            "road": stats[_ROAD],
            "u": stats[_U],
            "cost_tracking": float(stats[s["COST_TRACKING"]]),
            "cost_control": float(stats[s["COST_CONTROL"]]),
            "lateral_acc": float(stats[s["LATERAL_ACC"]]),
        }
        for key, col in _COUNTS:
            info[key] = int(stats[col])
        return info
    info = {
        "y": stats[:, _Y],
        "reference": stats[:, _REF],
        "road": stats[:, _ROAD],
        "u": stats[:, _U],
        "cost_tracking": stats[:, s["COST_TRACKING"]],
        "cost_control": stats[:, s["COST_CONTROL"]],
        "lateral_acc": stats[:, s["LATERAL_ACC"]],
    }
    for key, col in _COUNTS:
        info[key] = stats[:, col].astype(np.int64)
    return info


_Y = slice(STAT["Y"], STAT["Y"] + 6)
_REF = slice(STAT["REFERENCE"], STAT["REFERENCE"] + 6)
_ROAD = slice(STAT["ROAD"], STAT["ROAD"] + 4)
_U = slice(STAT["U"], STAT["U"] + 4)
_COUNTS = (
    ("clipped", STAT["CLIPPED"]),
    ("saturated_travel", STAT["SAT_TRAVEL"]),
    ("saturated_speed", STAT["SAT_SPEED"]),
    ("step", STAT["STEP"]),
    ("lift_off", STAT["LIFT_OFF"]),
    ("end_stop", STAT["END_STOP"]),
)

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


#: Every option of an env, from the Rust ``SimSpec`` (name, type, default, allowed, unit, doc).
SIM_OPTIONS: tuple[dict[str, Any], ...] = tuple(_core.sim_options())
#: The keyword options of the envs (the rest is set by the env class: scenario, num_envs, autoreset).
OPTION_NAMES: tuple[str, ...] = tuple(o["name"] for o in SIM_OPTIONS if not o["fixed_by_env"])
_FIXED = tuple(o["name"] for o in SIM_OPTIONS if o["fixed_by_env"])

#: The state layout, from Rust.
NX: int = _core.NX
NU: int = _core.NU
NW: int = _core.NW
NY: int = _core.NY
STATE_NAMES: tuple[str, ...] = tuple(_core.STATE_NAMES)
#: Slices of the state vector x: body, wheels, actuator extensions and speeds.
STATE = {
    "z": _core.STATE_INDEX["Z"],
    "theta": _core.STATE_INDEX["TH"],
    "phi": _core.STATE_INDEX["PH"],
    "wheel": slice(_core.STATE_INDEX["ZW"], _core.STATE_INDEX["ZW"] + NW),
    "wheel_speed": slice(_core.STATE_INDEX["ZWD"], _core.STATE_INDEX["ZWD"] + NW),
    "actuator": slice(_core.STATE_INDEX["UP"], _core.STATE_INDEX["UP"] + NU),
    "actuator_speed": slice(_core.STATE_INDEX["UPD"], _core.STATE_INDEX["UPD"] + NU),
}
ACTUATOR = STATE["actuator"]
ACTUATOR_SPEED = STATE["actuator_speed"]
#: Default episode length of a scenario, s (from Rust).
DEFAULT_DURATION: float = _core.DEFAULT_DURATION


def env_options() -> list[dict[str, Any]]:
    """The keyword options of the envs (what ``gym.make(..., **options)`` accepts)."""
    return [o for o in SIM_OPTIONS if not o["fixed_by_env"]]


def options_docstring(indent: str = "    ") -> str:
    """The options list of the env docstrings."""
    lines = []
    for o in env_options():
        unit = f", {o['unit']}" if o["unit"] else ""
        lines.append(f"{indent}- ``{o['name']}`` ({o['type']}, default ``{o['default']}``{unit}): {o['doc']}")
        lines.append(f"{indent}  Allowed: {o['allowed']}.")
    return "\n".join(lines)


def reject_fixed(options: dict[str, Any]) -> None:
    """A ``ConfigError`` for an option the env class sets itself (scenario, num_envs, autoreset)."""
    for key in _FIXED:
        if key in options:
            raise ConfigError(f"`{key}` is set by the env class and cannot be passed as an option")


def build_sim(scenario: str, num_envs: int, /, *, autoreset: str, **options: Any) -> _core.Sim:
    """Validate the options and build the Rust simulator (errors name the field and range).

    ``options`` are the keywords of :data:`OPTION_NAMES` (see ``docs/model.md``); an
    unknown one raises :class:`~taps_gym.errors.UnknownNameError` with the closest name.
    """
    if not isinstance(scenario, str):
        raise ConfigError(f"`scenario` must be a string like 'iso-c/zero', got {type(scenario).__name__}")
    reject_fixed(options)
    randomize = options.get("randomize")
    if randomize:
        if not isinstance(randomize, dict):
            raise ConfigError(f"invalid value for `randomize`: {randomize!r} (allowed: a dict, or None)")
        options["randomize"] = {k: _distribution(k, v) for k, v in randomize.items()}
    return _core.Sim({"scenario": scenario, "num_envs": num_envs, "autoreset": autoreset, **options})


def _distribution(name: str, spec: Any) -> tuple[str, float, float]:
    """``("uniform" | "scale", low, high)`` from a tuple, list or TOML array."""
    if isinstance(spec, (list, tuple)) and len(spec) == 3:
        kind, low, high = spec
        try:
            return str(kind), float(low), float(high)
        except (TypeError, ValueError, OverflowError):
            pass
    raise ConfigError(
        f'invalid value for `randomize.{name}`: {spec!r} (allowed: ("uniform" | "scale", low, high))'
    )


#: Seeds are taken modulo 2**64 (the Rust side's u64).
SEED_MASK = 0xFFFF_FFFF_FFFF_FFFF


def checked_seed(seed: Any, field: str = "seed") -> int:
    """``seed`` as the u64 a car is seeded with; a ``ConfigError`` unless it is an integer >= 0."""
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"invalid value for `{field}`: {seed!r} (allowed: an integer >= 0, or None)")
    return int(seed) & SEED_MASK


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

    Values are views into ``stats``: pass a fresh array, never a reused buffer. A batch's counts
    are converted from ``stats``; the vector env's rows (``Sim.step_fields``) hold them as
    integers already, and it views them (``count_views(step_field_counts(stats))``) instead.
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
    info = stat_views(stats)
    # The count columns are adjacent: one strided pass converts them all.
    info.update(count_views(stats[:, _COUNT_COLS].astype(np.int64)))
    return info


def step_field_counts(stats: np.ndarray) -> np.ndarray:
    """The counts of rows written by ``Sim.step_fields`` (N × stat_n), as an N × ``COUNT_FIELDS``
    int64 view: those rows hold them as int64 in the count columns' 8 bytes, so that the vector
    env's integer counts are views of its rows and the kernel writes each count once."""
    return stats[:, _COUNT_COLS].view(np.int64)


def count_views(counts: np.ndarray) -> dict[str, np.ndarray]:
    """The info keys of a batch's counts (``counts`` is N × ``COUNT_FIELDS``), as column views.

    Column by column: iterating ``counts.T`` makes the same views at about twice the cost.
    """
    return {key: counts[:, j] for j, key in enumerate(COUNT_KEYS)}


def stat_views(stats: np.ndarray) -> dict[str, np.ndarray]:
    """The info keys of a batch's float statistics (``stats`` is N × stat_n), as views into it.

    A vector env that reuses its ``stats`` buffer (``copy=False``) makes them once.
    """
    s = STAT
    return {
        "y": stats[:, _Y],
        "reference": stats[:, _REF],
        "road": stats[:, _ROAD],
        "u": stats[:, _U],
        "cost_tracking": stats[:, s["COST_TRACKING"]],
        "cost_control": stats[:, s["COST_CONTROL"]],
        "lateral_acc": stats[:, s["LATERAL_ACC"]],
    }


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
_COUNT_COLS = slice(_COUNTS[0][1], _COUNTS[-1][1] + 1)
assert [c for _, c in _COUNTS] == list(range(_COUNT_COLS.start, _COUNT_COLS.stop)), (
    "count columns not adjacent"
)
#: The info keys of the count columns, in the order of the columns of ``step_field_counts``.
COUNT_KEYS = tuple(key for key, _ in _COUNTS)
#: Number of count columns (adjacent in the statistics row, from ``STAT["CLIPPED"]``).
COUNT_FIELDS = len(_COUNTS)

"""Scenario suites: named sets of scenarios in TOML (the built-in ones in the package's ``data/suites/``).

A suite file has one ``[suite]`` table and a list of ``[[scenario]]`` tables::

    [suite]
    name = "paper"
    seeds = 5

    [[scenario]]
    name = "iso-c/zero"      # "{road}/{reference}"
    duration = 60.0          # s (default 15)
    fit_window = [5.0, 60.0] # s, the window metrics are computed over

Unknown keys are errors that name the key and its line.
"""

from __future__ import annotations

import os
import re
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from taps_gym import registry
from taps_gym.config import DEFAULT_DURATION, SIM_OPTIONS
from taps_gym.errors import ConfigError, UnknownNameError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

DEFAULT_FIT_START = 5.0

# The env options a suite may set come from the Rust ``SimSpec`` (``OptionInfo.suite`` / ``.scenario``).
SUITE_KEYS = {"name", "description", "seeds"} | {o["name"] for o in SIM_OPTIONS if o["suite"]}
SCENARIO_KEYS = {"name", "label", "fit_window", "seeds"} | {o["name"] for o in SIM_OPTIONS if o["scenario"]}


def suites_dir() -> Path:
    """Where the built-in suites live: ``$TAPS_SUITES_DIR`` or the package's ``data/suites``."""
    return registry.suites_dir()


@dataclass(frozen=True)
class ScenarioSpec:
    """One scenario of a suite, with everything needed to build its env."""

    name: str
    duration: float = DEFAULT_DURATION
    fit_window: tuple[float, float] = (DEFAULT_FIT_START, DEFAULT_DURATION)
    seeds: int = 1
    dt: float = 0.01
    label: str = ""
    preset: str = "default"
    params: dict[str, Any] = field(default_factory=dict)
    road_options: dict[str, Any] = field(default_factory=dict)
    reference_options: dict[str, Any] = field(default_factory=dict)
    randomize: dict[str, Any] = field(default_factory=dict)
    plant: str = "linear"
    plant_options: dict[str, Any] = field(default_factory=dict)

    @property
    def key(self) -> str:
        """The scenario's name in results: its label, or its name when it has none."""
        return self.label or self.name

    @property
    def road(self) -> str:
        return self.name.split("/", 1)[0]

    @property
    def reference(self) -> str:
        return self.name.split("/", 1)[1] if "/" in self.name else "zero"

    def env_kwargs(self, **overrides: Any) -> dict[str, Any]:
        """Keyword arguments of ``FullCarEnv`` / ``FullCarVectorEnv`` for this scenario."""
        kw: dict[str, Any] = {
            "scenario": self.name,
            "duration": self.duration,
            "dt": self.dt,
            "preset": self.preset,
        }
        if self.params:
            kw["params"] = dict(self.params)
        if self.road_options:
            kw["road_options"] = dict(self.road_options)
        if self.reference_options:
            kw["reference_options"] = dict(self.reference_options)
        if self.randomize:
            kw["randomize"] = {k: tuple(v) for k, v in self.randomize.items()}
        if self.plant != "linear":
            kw["plant"] = self.plant
        if self.plant_options:
            kw["plant_options"] = dict(self.plant_options)
        kw.update(overrides)
        return kw

    def make_vec(self, num_envs: int | None = None, **overrides: Any):
        """The native vector env of this scenario (``num_envs`` defaults to the suite's seeds)."""
        from taps_gym.vector import FullCarVectorEnv

        return FullCarVectorEnv(num_envs=num_envs or self.seeds, **self.env_kwargs(**overrides))


@dataclass(frozen=True)
class Suite:
    """A named list of scenarios."""

    name: str
    description: str
    scenarios: tuple[ScenarioSpec, ...]
    path: Path | None = None

    def __iter__(self):
        return iter(self.scenarios)

    def __len__(self) -> int:
        return len(self.scenarios)

    def __getitem__(self, name: str) -> ScenarioSpec:
        for s in self.scenarios:
            if s.name == name or s.label == name:
                return s
        raise UnknownNameError(
            f"unknown scenario {name!r} in suite {self.name!r}; valid: {', '.join(s.name for s in self.scenarios)}"
        )


def with_randomization(suite: Suite, source: Suite) -> Suite:
    """``suite``'s scenarios with the plant, preset and parameter randomization of ``source``.

    ``taps train --randomize robustness`` trains on the paper's scenarios with the robustness
    track's randomized cars; the source takes its settings from its first scenario.
    """
    if not len(source):
        raise ConfigError(f"suite {source.name!r} has no scenarios to take a randomization from")
    ref = source.scenarios[0]
    scenarios = tuple(
        replace(
            s,
            randomize=dict(ref.randomize),
            plant=ref.plant,
            plant_options=dict(ref.plant_options),
            preset=ref.preset,
        )
        for s in suite
    )
    return Suite(
        name=f"{suite.name}+{source.name}",
        description=f"{suite.description} (randomized as {source.name})",
        scenarios=scenarios,
        path=suite.path,
    )


def available_suites() -> list[str]:
    """Names of the built-in suites."""
    return registry.available_suites()


def _line_of(text: str, key: str, after: int = 0) -> int:
    pat = re.compile(rf"^\s*{re.escape(key)}\s*=", re.MULTILINE)
    m = pat.search(text, after)
    return text.count("\n", 0, m.start()) + 1 if m else 0


def _check_keys(
    table: dict[str, Any], allowed: set[str], where: str, text: str, path: str, after: int = 0
) -> None:
    for key in table:
        if key not in allowed:
            line = _line_of(text, key, after)
            raise ConfigError(
                f"{path}:{line}: unknown key `{key}` in {where} (allowed: {', '.join(sorted(allowed))})"
            )


def load_suite(name_or_path: str | os.PathLike[str]) -> Suite:
    """Load a built-in suite by name (``"paper"``) or a suite TOML file by path.

    A path that does not exist but names a file of the package data the way results
    record it (``suites/paper.toml``, see :func:`taps_gym.registry.portable_path`) is that file.
    """
    p = Path(name_or_path)
    if not p.suffix:
        found = registry.suite_file(str(name_or_path))
        if found is None:
            raise UnknownNameError(
                f"unknown suite {str(name_or_path)!r}; valid: {', '.join(available_suites())}"
            )
        p = found
    elif not p.is_file():
        p = registry.from_portable(p)
    if not p.is_file():
        raise ConfigError(f"suite file {str(p)!r} does not exist")
    text = p.read_text()
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{p}: invalid TOML: {e}") from None
    _check_keys(data, {"suite", "scenario"}, "the top level", text, str(p))
    head = data.get("suite", {})
    _check_keys(head, SUITE_KEYS, "[suite]", text, str(p))
    seeds = int(head.get("seeds", 1))
    if seeds < 1:
        raise ConfigError(f"{p}:{_line_of(text, 'seeds')}: `seeds` = {seeds} (allowed: an integer >= 1)")
    dt = float(head.get("dt", 0.01))
    scenarios = []
    offsets = [m.start() for m in re.finditer(r"^\s*\[\[scenario\]\]", text, re.MULTILINE)]
    for i, s in enumerate(data.get("scenario", [])):
        after = offsets[i] if i < len(offsets) else 0
        _check_keys(s, SCENARIO_KEYS, f"[[scenario]] #{i + 1}", text, str(p), after)
        if "name" not in s:
            raise ConfigError(f'{p}: [[scenario]] #{i + 1} has no `name` (e.g. name = "iso-c/zero")')
        duration = float(s.get("duration", DEFAULT_DURATION))
        window = s.get("fit_window", [min(DEFAULT_FIT_START, duration / 3), duration])
        if len(window) != 2 or not (0 <= window[0] < window[1] <= duration):
            line = _line_of(text, "fit_window", after)
            raise ConfigError(
                f"{p}:{line}: `fit_window` = {window} (allowed: [start, stop] with 0 <= start < stop <= duration)"
            )
        params = {**head.get("params", {}), **s.get("params", {})}
        scenarios.append(
            ScenarioSpec(
                name=str(s["name"]),
                duration=duration,
                fit_window=(float(window[0]), float(window[1])),
                seeds=int(s.get("seeds", seeds)),
                dt=dt,
                label=str(s.get("label", "")),
                preset=str(s.get("preset", head.get("preset", "default"))),
                params=params,
                road_options=dict(s.get("road_options", {})),
                reference_options=dict(s.get("reference_options", {})),
                randomize={**head.get("randomize", {}), **s.get("randomize", {})},
                plant=str(s.get("plant", head.get("plant", "linear"))),
                plant_options={**head.get("plant_options", {}), **s.get("plant_options", {})},
            )
        )
    if not scenarios:
        raise ConfigError(f"{p}: the suite has no [[scenario]] tables")
    return Suite(
        name=str(head.get("name", p.stem)),
        description=str(head.get("description", "")),
        scenarios=tuple(scenarios),
        path=p,
    )

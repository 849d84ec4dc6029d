"""Type stubs of the compiled extension ``taps_gym._core`` (thin bindings of the Rust core)."""

from typing import Any

import numpy as np
import numpy.typing as npt

__version__: str
STAT: dict[str, int]
DONE_TRUNCATED: int
DONE_TERMINATED: int
DONE_RESET: int
PAPER_SCENARIOS: list[str]
ROAD_NAMES: list[str]
REFERENCE_NAMES: list[str]
PARAM_NAMES: list[str]
MAX_OMEGA_C_DT: float

class Sim:
    """N TAPS cars of one scenario, stepped together in Rust."""

    def __init__(
        self,
        scenario: str,
        num_envs: int = 1,
        *,
        dt: float = 0.01,
        duration: float | None = None,
        road_hold: str = "foh",
        obs_mode: str = "full",
        preview_steps: int = 20,
        scaled: bool = False,
        q: list[float] | None = None,
        r: list[float] | None = None,
        preset: str = "default",
        params: dict[str, float | None] | None = None,
        road_options: dict[str, Any] | None = None,
        reference_options: dict[str, Any] | None = None,
        autoreset: str = "disabled",
        threads: int | None = None,
        randomize: dict[str, tuple[str, float, float]] | None = None,
        plant: str = "linear",
        plant_options: dict[str, Any] | None = None,
    ) -> None: ...
    @property
    def num_envs(self) -> int: ...
    @property
    def obs_dim(self) -> int: ...
    @property
    def episode_steps(self) -> int: ...
    @property
    def dt(self) -> float: ...
    @property
    def scenario_name(self) -> str: ...
    def layout(self) -> list[dict[str, Any]]: ...
    def params(self) -> dict[str, Any]: ...
    def weights(self) -> tuple[list[float], list[float]]: ...
    def reset(self, seeds: list[int], obs: npt.NDArray[np.float32]) -> None: ...
    def reset_one(self, i: int, seed: int, obs: npt.NDArray[np.float32]) -> None: ...
    def reset_next(self, i: int, obs: npt.NDArray[np.float32]) -> None: ...
    def step(
        self,
        actions: npt.NDArray[np.float32] | npt.NDArray[np.float64],
        obs: npt.NDArray[np.float32],
        stats: npt.NDArray[np.float64],
        done: npt.NDArray[np.uint8],
    ) -> None: ...
    def terminal_obs(self) -> npt.NDArray[np.float32]: ...
    def terminal_obs_row(self, i: int, out: npt.NDArray[np.float32]) -> None: ...
    def state(self, i: int) -> npt.NDArray[np.float64]: ...
    def step_index(self, i: int) -> int: ...
    def car_params(self, i: int) -> dict[str, Any]: ...
    def discrete_model(self) -> dict[str, Any]: ...

def linear_system(
    dt: float = 0.01, preset: str = "default", params: dict[str, float | None] | None = None
) -> dict[str, Any]: ...

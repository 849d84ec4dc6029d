"""Type stubs of the compiled extension ``taps_gym._core`` (thin bindings of the Rust core)."""

from typing import Any, TypedDict, final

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
DEFAULT_DURATION: float
MAX_PREVIEW_STEPS: int
NX: int
NU: int
NW: int
NY: int
STATE_NAMES: list[str]
OUTPUT_NAMES: list[str]
STATE_INDEX: dict[str, int]

def sim_options() -> list[dict[str, Any]]: ...
def obs_layout(obs_mode: str = "full", preview_steps: int = 20) -> list[dict[str, Any]]: ...

# BEGIN GENERATED: python -m taps_gym.schema
class SimOptions(TypedDict, total=False):
    """The options of ``Sim`` (the Rust ``SimSpec``)."""

    scenario: str
    num_envs: int
    dt: float
    duration: float | None
    road_hold: str
    obs_mode: str
    preview_steps: int
    scaled: bool
    q: list[float] | None
    r: list[float] | None
    preset: str
    params: dict[str, float | None] | None
    road_options: dict[str, Any] | None
    reference_options: dict[str, Any] | None
    autoreset: str
    threads: int | None
    randomize: dict[str, tuple[str, float, float]] | None
    plant: str
    plant_options: dict[str, Any] | None
    memory_limit: float

# END GENERATED

@final
class Sim:
    """N TAPS cars of one scenario, stepped together in Rust."""

    def __new__(cls, options: SimOptions) -> Sim: ...
    def spec(self) -> dict[str, Any]: ...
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
    def step_fields(
        self,
        actions: npt.NDArray[np.float32] | npt.NDArray[np.float64],
        obs: npt.NDArray[np.float32],
        stats: npt.NDArray[np.float64],
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_], npt.NDArray[np.bool_]]: ...
    def terminal_obs(self) -> npt.NDArray[np.float32]: ...
    def terminal_obs_row(self, i: int, out: npt.NDArray[np.float32]) -> None: ...
    def state(self, i: int) -> npt.NDArray[np.float64]: ...
    def step_index(self, i: int) -> int: ...
    def car_params(self, i: int) -> dict[str, Any]: ...
    def discrete_model(self) -> dict[str, Any]: ...

def linear_system(
    dt: float = 0.01, preset: str = "default", params: dict[str, float | None] | None = None
) -> dict[str, Any]: ...

@final
class McapWriter:
    """An MCAP file of JSON channels (the Rust ``mcap`` crate), chunked and flushed at least every
    ``flush_interval`` seconds, so a crash loses at most that much."""

    def __new__(
        cls, path: str, *, chunk_size: int = 262144, flush_interval: float = 0.5, profile: str = "taps-gym"
    ) -> McapWriter: ...
    @property
    def path(self) -> str: ...
    @property
    def messages(self) -> int: ...
    @property
    def flushes(self) -> int: ...
    @property
    def closed(self) -> bool: ...
    def add_channel(
        self, topic: str, schema_name: str, json_schema: str, metadata: dict[str, str] | None = None
    ) -> int: ...
    def write(
        self, channel: int, log_time_ns: int, data: bytes, publish_time_ns: int | None = None
    ) -> None: ...
    def flush(self) -> None: ...
    def close(self) -> int: ...
    def __enter__(self) -> McapWriter: ...
    def __exit__(self, *args: object) -> bool: ...

@final
class LqrAgent:
    """The paper's LQR with reference and road preview, on a ``Sim``'s model."""

    def __new__(
        cls, sim: Sim, mode: str = "frozen", preview_steps: int | None = None, road_model: str | None = None
    ) -> LqrAgent: ...
    def act(self, obs: npt.NDArray[np.float32], actions: npt.NDArray[np.float32]) -> None: ...
    def control(self, obs: npt.NDArray[np.float32]) -> list[float]: ...
    def riccati(self) -> dict[str, Any]: ...
    @property
    def mode(self) -> str: ...
    @property
    def road_model(self) -> str: ...

@final
class MpcAgent:
    """The constrained MPC (a QP per step: active set, clarabel as reference and fallback)."""

    def __new__(
        cls,
        sim: Sim,
        horizon: int = 20,
        speed_constraints: bool | None = None,
        travel_state_constraints: bool | None = None,
        threads: int | None = None,
        road_model: str | None = None,
        solver: str = "active-set",
        warm_start: bool = True,
    ) -> MpcAgent: ...
    def act(self, obs: npt.NDArray[np.float32], actions: npt.NDArray[np.float32]) -> None: ...
    def stats(self) -> dict[str, Any]: ...
    def last_status(self) -> list[str]: ...
    def last_plan(self, i: int) -> list[float]: ...
    def qp(self, obs: npt.NDArray[np.float32]) -> dict[str, Any]: ...
    @property
    def horizon(self) -> int: ...
    @property
    def road_model(self) -> str: ...
    @property
    def solver(self) -> str: ...
    @property
    def constraints(self) -> tuple[bool, bool]: ...

def solve_dare(
    a: npt.NDArray[np.float64],
    b: npt.NDArray[np.float64],
    q: npt.NDArray[np.float64],
    r: npt.NDArray[np.float64],
) -> dict[str, Any]: ...
def clairvoyant_bound(
    sim: Sim,
    seeds: list[int],
    limits: bool = True,
    tol: float = 1e-10,
    max_iter: int = 200,
    threads: int | None = None,
    plans: bool = False,
    signals: bool = False,
) -> dict[str, Any]:
    """The clairvoyant bound J* of ``sim``'s scenario for each seed (``taps_gym.bound``)."""
    ...

@final
class OnnxAgent:
    """An exported policy (``taps export --onnx``): raw observation in, env action out, on the direct MLP evaluator or on tract-onnx (``backend``)."""

    def __new__(cls, path: str) -> OnnxAgent: ...
    def act(self, obs: npt.NDArray[np.float32], actions: npt.NDArray[np.float32]) -> None: ...
    def metadata(self) -> list[tuple[str, str]]: ...
    @property
    def obs_dim(self) -> int: ...
    @property
    def action_dim(self) -> int: ...
    @property
    def path(self) -> str: ...
    @property
    def backend(self) -> str: ...
    @property
    def tract_reason(self) -> str | None: ...

# -- the Rust deploy runtime (crate taps-deploy) ---------------------------------------------------

def deploy_crc8_autosar(data: bytes) -> int:
    """CRC-8/AUTOSAR (poly 0x2F, init 0xFF, xorout 0xFF) through the ``crc`` crate."""

def deploy_stop_signals() -> list[int]:
    """The signal numbers that stop a deploy session at a tick boundary (the Rust runtime's list)."""

def deploy_check_rate(preset: str, params: dict[str, Any] | None, rate: float, field: str = "rate") -> None:
    """Checks that the period 1/rate resolves the model of ``preset`` with ``params`` overridden
    (a ``ConfigError`` naming ``field`` otherwise; the binary's own check)."""

@final
class DeployCodec:
    """The shipped DBC's codec in Rust: raw integer units, strict encoding."""

    def __new__(cls) -> DeployCodec: ...
    def messages(self) -> list[tuple[str, int]]: ...
    def raw_range(self, message: str, signal: str) -> tuple[int, int]: ...
    def encode(self, message: str, values: dict[str, float], counter: int) -> bytes: ...
    def decode(
        self, frame_id: int, data: bytes
    ) -> tuple[str, dict[str, int], dict[str, float], int | None, bool, bool] | None:
        """(name, raw values, physical values, counter, crc_ok, length_ok); None outside the DBC."""

def deploy_sensor_matrix(params: dict[str, Any], dt: float) -> list[list[float]]:
    """The sensor matrix (17 × 22) of the car's measurements on the discrete model of ``params`` at ``dt``."""

@final
class DeployKalman:
    """The deploy runtime's steady-state Kalman filter on the discrete model of ``params`` at ``dt``."""

    def __new__(
        cls,
        params: dict[str, Any],
        dt: float,
        sensor_noise: list[float] | None = None,
        road_step_sigma: float = 0.005,
        road_rho: float = 0.995,
        process_sigma: float = 1e-05,
        resolution: list[float] | None = None,
    ) -> DeployKalman: ...
    def update(self, y: list[float] | None = None) -> list[float]:
        """The measurement update with the 17 sensors (None: predict only); returns x̂ (22)."""
    def predict(self, u: list[float]) -> None:
        """The time update with the demand ``u`` (4)."""
    def reset(self, x0: list[float] | None = None) -> None:
        """Back to zero, or to the state ``x0`` (22) with a zero road."""
    @property
    def x(self) -> list[float]: ...
    @property
    def road(self) -> list[float]: ...
    @property
    def gain(self) -> list[list[float]]: ...
    @property
    def spectral_radius(self) -> float: ...
    @property
    def updates(self) -> int: ...
    @property
    def skipped(self) -> int: ...

@final
class DeployController:
    """The deploy host's controller: the agent of a spec built from the model, and its FULL
    observation from the estimate and the scenario spec's previews (no simulator)."""

    def __new__(
        cls,
        agent: str = "mpc",
        reference: str = "step",
        reference_options: dict[str, Any] | None = None,
        preset: str = "vehicle",
        params: dict[str, Any] | None = None,
        dt: float = 0.01,
        preview_steps: int = 20,
        duration: float = 20.0,
        road_profile: str | None = None,
        road_preview: str = "hold",
        scaled: bool = False,
    ) -> DeployController: ...
    def observe(
        self, x_hat: list[float], road_hat: list[float], k: int, road: list[float] | None = None
    ) -> npt.NDArray[np.float32]:
        """The observation of step ``k`` from x̂ (22) and the road under the wheels (4);
        ``road`` ((H+1)·4) replaces the held road preview."""
    def act(self) -> list[float]:
        """The agent's action (u / travel, 4) on the last observation built."""
    def reference(self, k: int) -> list[float]:
        """y_d at step ``k`` (6)."""
    def layout(self) -> list[dict[str, Any]]: ...
    def params(self) -> dict[str, Any]: ...
    @property
    def obs_dim(self) -> int: ...
    @property
    def preview_steps(self) -> int: ...
    @property
    def scaled(self) -> bool: ...
    @property
    def agent_name(self) -> str: ...

@final
class DeploySupervisor:
    """The Rust safety supervisor on the TAPS message set; every method takes the time ``now``.

    Outputs are ``(mode, speeds, state, fault, limited, rx_valid_mask)`` with the codes of
    ``taps_gym.deploy.supervisor.Mode``/``State``/``Fault``.
    """

    def __new__(
        cls,
        period: float = 0.01,
        v_max: float = 0.3,
        a_max: float = 20.0,
        operator_timeout: float | None = None,
        timeout_periods: float = 5.0,
        deadline: float | None = None,
        bad_frames_limit: int = 3,
        recover_frames: int = 5,
        frozen_frames: int = 10,
        max_counter_delta: int = 2,
    ) -> DeploySupervisor: ...
    def on_frame(self, frame_id: int, data: bytes, now: float) -> bool: ...
    def on_decoded(
        self,
        message: str,
        signals: dict[str, float],
        counter: int | None,
        crc_ok: bool,
        length_ok: bool,
        now: float,
        raw: bool = False,
    ) -> bool: ...
    def step(
        self, command: list[float] | None, inputs_time: float | None, now: float
    ) -> tuple[int, list[float], int, int, bool, int]: ...
    def check_timeouts(self, now: float) -> None: ...
    def arm(self, now: float) -> bool: ...
    def disarm(self, now: float) -> None: ...
    def reset(self, now: float) -> None: ...
    def estop(self, now: float, reason: str, fault: int = 12) -> None: ...
    def shutdown(
        self, now: float, reason: str, clean: bool
    ) -> tuple[int, list[float], int, int, bool, int]: ...
    def interrupt(self, now: float, reason: str) -> tuple[int, list[float], int, int, bool, int]: ...
    @property
    def state(self) -> int: ...
    @property
    def fault(self) -> int: ...
    @property
    def limited_count(self) -> int: ...
    @property
    def foreign_frames(self) -> int: ...
    @property
    def events_dropped(self) -> int: ...
    @property
    def max_step(self) -> float: ...
    def inputs_valid(self, now: float) -> bool: ...
    def rx_valid_mask(self, now: float) -> int: ...
    def input_stats(self, now: float) -> list[tuple[str, int, int, bool]]: ...
    def events(self) -> list[tuple[float, str, int, int, int, str]]: ...
    def drain_events(self) -> list[tuple[float, str, int, int, int, str]]: ...
    def command_frames(
        self,
        output: tuple[int, list[float], int, int, bool, int],
        exec_time: float,
        late_ticks: int,
    ) -> list[tuple[int, bytes]]: ...

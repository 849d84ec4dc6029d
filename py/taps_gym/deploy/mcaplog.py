"""MCAP logs of sim episodes and deploy sessions, one JSON-schema set for both (docs/design.md §9).

The schemas are data (``log_schemas.json``), shared with the ``taps-deploy`` binary, which
writes the same topics from Rust (``deploy/src/log.rs``).

Writing goes through the Rust ``mcap`` crate (``taps_gym._core.McapWriter``), which
finishes a chunk at least every ``flush_interval`` (0.5 s by default), so a crash
loses at most that much. Reading uses the Python ``mcap`` package and tolerates a
file cut off mid-chunk (:func:`read_log`).

Topics (schema):

- ``/session`` (taps.Session): what ran: kind, agent, scenario/reference, parameters, limits.
- ``/body/state`` (taps.BodyState): the 17 sensor entries as the host saw them; in sim
  episodes and on the HIL car also the true state x and outputs y.
- ``/reference`` (taps.Reference): y_d.
- ``/estimate`` (taps.EstimatedState): the estimator's x̂ and road.
- ``/command/agent`` (taps.AgentCommand): the agent's action, its demand u and the LPF speed.
- ``/command/supervised`` (taps.SupervisedCommand): what was sent: mode, state, fault, speeds.
- ``/can/frames`` (taps.CanFrame): every raw frame received or sent.
- ``/supervisor/events`` (foxglove.Log): supervisor transitions and notes.
- ``/attitude`` (foxglove.PoseInFrame): heave, pitch and roll as a pose of ``base_link``.
- ``/timing`` (taps.Timing): the deploy loop's period, latency and execution time.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from taps_gym import _core

__all__ = ["SCHEMAS", "TOPICS", "LogData", "SessionLog", "read_log"]


#: The one schema set (``log_schemas.json`` beside this module; the ``taps-deploy`` binary embeds
#: the same file): topic → schema name, and schema name → JSON schema.
_SCHEMA_FILE = json.loads(resources.files("taps_gym.deploy").joinpath("log_schemas.json").read_text("utf-8"))
TOPICS: dict[str, str] = dict(_SCHEMA_FILE["topics"])
SCHEMAS: dict[str, dict[str, Any]] = dict(_SCHEMA_FILE["schemas"])


def _list(v: Any) -> list[float | None]:
    """A JSON-safe list: non-finite entries become null."""
    out: list[float | None] = []
    for x in np.ravel(np.asarray(v, dtype=np.float64)).tolist():
        out.append(x if math.isfinite(x) else None)
    return out


def _stamp(t_ns: int) -> dict[str, int]:
    return {"sec": int(t_ns // 1_000_000_000), "nsec": int(t_ns % 1_000_000_000)}


def attitude_quaternion(theta: float, phi: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of pitch θ about +y (front down) after roll φ about +x (left up): q = q_y(θ)·q_x(φ)."""
    cy, sy = math.cos(theta / 2), math.sin(theta / 2)
    cx, sx = math.cos(phi / 2), math.sin(phi / 2)
    return (cy * sx, sy * cx, -sy * sx, cy * cx)


class SessionLog:
    """Writes one session (or a set of sim episodes) to an MCAP file."""

    def __init__(self, path: str | Path, kind: str, config: dict[str, Any], flush_interval: float = 0.5):
        self.path = Path(path)
        self._w = _core.McapWriter(str(self.path), flush_interval=flush_interval)
        self._ch = {
            topic: self._w.add_channel(topic, schema, json.dumps(SCHEMAS[schema]))
            for topic, schema in TOPICS.items()
        }
        self.write("/session", 0, {"kind": kind, "config": _jsonable(config)})

    def write(self, topic: str, t_ns: int, msg: dict[str, Any]) -> None:
        msg = {"timestamp": _stamp(t_ns), **msg}
        self._w.write(self._ch[topic], int(t_ns), json.dumps(msg, separators=(",", ":")).encode())

    def body(
        self,
        t_ns: int,
        tick: int,
        sensors: np.ndarray,
        *,
        complete: bool = True,
        active: bool = True,
        x: np.ndarray | None = None,
        y: np.ndarray | None = None,
        episode: int = 0,
    ) -> None:
        msg: dict[str, Any] = {
            "tick": tick,
            "episode": episode,
            "active": active,
            "sensors": _list(sensors),
            "complete": complete,
        }
        if x is not None:
            msg["x"] = _list(x)
        if y is not None:
            msg["y"] = _list(y)
        self.write("/body/state", t_ns, msg)
        sens = np.asarray(sensors, dtype=np.float64)
        qx, qy, qz, qw = (
            attitude_quaternion(float(sens[1]), float(sens[2]))
            if np.isfinite(sens[:3]).all()
            else (0, 0, 0, 1)
        )
        self.write(
            "/attitude",
            t_ns,
            {
                "frame_id": "base_link",
                "pose": {
                    "position": {"x": 0.0, "y": 0.0, "z": float(sens[0]) if math.isfinite(sens[0]) else 0.0},
                    "orientation": {"x": qx, "y": qy, "z": qz, "w": qw},
                },
            },
        )

    def reference(self, t_ns: int, tick: int, y_d: np.ndarray, episode: int = 0) -> None:
        self.write("/reference", t_ns, {"tick": tick, "episode": episode, "y_d": _list(y_d)})

    def estimate(
        self,
        t_ns: int,
        tick: int,
        x: np.ndarray,
        road: np.ndarray | None = None,
        episode: int = 0,
        road_preview: np.ndarray | None = None,
    ) -> None:
        msg: dict[str, Any] = {"tick": tick, "episode": episode, "x": _list(x)}
        if road is not None:
            msg["road"] = _list(road)
        if road_preview is not None:
            msg["road_preview"] = _list(road_preview)
        self.write("/estimate", t_ns, msg)

    def agent(
        self,
        t_ns: int,
        tick: int,
        action: np.ndarray | None,
        u: np.ndarray | None,
        v_desired: np.ndarray | None,
        *,
        ok: bool = True,
        compute_s: float = 0.0,
        episode: int = 0,
    ) -> None:
        nan4 = np.full(4, np.nan)
        self.write(
            "/command/agent",
            t_ns,
            {
                "tick": tick,
                "episode": episode,
                "action": _list(nan4 if action is None or np.size(action) != 4 else action),
                "u": _list(nan4 if u is None else u),
                "v_desired": _list(nan4 if v_desired is None or np.size(v_desired) != 4 else v_desired),
                "ok": bool(ok),
                "compute_s": float(compute_s),
            },
        )

    def supervised(
        self,
        t_ns: int,
        tick: int,
        mode: str,
        state: str,
        fault: str,
        v: np.ndarray,
        u_applied: np.ndarray,
        limited: bool,
        episode: int = 0,
    ) -> None:
        self.write(
            "/command/supervised",
            t_ns,
            {
                "tick": tick,
                "episode": episode,
                "mode": mode,
                "state": state,
                "fault": fault,
                "v": _list(v),
                "u_applied": _list(u_applied),
                "limited": bool(limited),
            },
        )

    def frame(
        self, t_ns: int, direction: str, frame_id: int, name: str | None, data: bytes, bus_time: float
    ) -> None:
        self.write(
            "/can/frames",
            t_ns,
            {
                "dir": direction,
                "id": int(frame_id),
                "name": name,
                "data": bytes(data).hex(),
                "bus_time": float(bus_time),
            },
        )

    def event(self, t_ns: int, level: int, message: str, name: str = "supervisor") -> None:
        self.write(
            "/supervisor/events",
            t_ns,
            {"level": int(level), "message": message, "name": name, "file": "", "line": 0},
        )

    def timing(
        self,
        t_ns: int,
        tick: int,
        period: float | None,
        latency: float | None,
        exec_s: float,
        complete: bool,
        window_offset: float | None = None,
        queue: float | None = None,
    ) -> None:
        self.write(
            "/timing",
            t_ns,
            {
                "tick": tick,
                "period_s": period,
                "latency_s": latency,
                "exec_s": float(exec_s),
                "complete": bool(complete),
                "window_offset_s": window_offset,
                "queue_s": queue,
            },
        )

    def flush(self) -> None:
        self._w.flush()

    @property
    def messages(self) -> int:
        return self._w.messages

    def close(self) -> int:
        return self._w.close()


def _jsonable(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if isinstance(v, (np.floating, np.integer)):
        return v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, (str, int, float, bool)) or v is None:
        return v
    return str(v)


@dataclass
class LogData:
    """The messages of an MCAP log by topic: lists of (log_time_ns, message dict)."""

    topics: dict[str, list[tuple[int, dict[str, Any]]]] = field(default_factory=dict)
    truncated: bool = False
    error: str = ""

    def __getitem__(self, topic: str) -> list[tuple[int, dict[str, Any]]]:
        return self.topics.get(topic, [])

    @property
    def session(self) -> dict[str, Any]:
        msgs = self["/session"]
        return msgs[0][1] if msgs else {}

    def count(self) -> int:
        return sum(len(v) for v in self.topics.values())

    def last_time_ns(self) -> int:
        return max((m[-1][0] for m in self.topics.values() if m), default=0)


def read_log(path: str | Path) -> LogData:
    """Every JSON message of an MCAP file, in file order; a file cut off (a crash) reads up to the cut."""
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    out = LogData()
    channels: dict[int, str] = {}
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False).records:
                if isinstance(rec, Channel):
                    channels[rec.id] = rec.topic
                elif isinstance(rec, Message):
                    topic = channels.get(rec.channel_id, f"#{rec.channel_id}")
                    out.topics.setdefault(topic, []).append((rec.log_time, json.loads(rec.data)))
        except Exception as e:  # a truncated chunk or record: keep what came before
            out.truncated = True
            out.error = f"{type(e).__name__}: {e}"
    return out

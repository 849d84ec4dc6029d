"""MCAP logs of sim episodes and deploy sessions, one JSON-schema set for both (docs/design.md §9).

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
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from taps_gym import _core

__all__ = ["SCHEMAS", "TOPICS", "LogData", "SessionLog", "read_log"]


def _arr(n: int, desc: str) -> dict[str, Any]:
    return {
        "type": "array",
        "items": {"type": ["number", "null"]},
        "minItems": n,
        "maxItems": n,
        "description": desc,
    }


_TIME = {
    "type": "object",
    "title": "time",
    "properties": {"sec": {"type": "integer", "minimum": 0}, "nsec": {"type": "integer", "minimum": 0}},
}
_TICK = {"type": "integer", "description": "deploy tick or sim step index"}
_EPISODE = {"type": "integer", "description": "episode index in a sim recording (0 in a deploy session)"}


def _obj(title: str, props: dict[str, Any], required: Iterable[str] = ()) -> dict[str, Any]:
    return {
        "$schema": "http://json-schema.org/draft-07/schema#",
        "title": title,
        "type": "object",
        "properties": {"timestamp": _TIME, **props},
        "required": ["timestamp", *required],
    }


SCHEMAS: dict[str, dict[str, Any]] = {
    "taps.Session": _obj(
        "taps.Session",
        {
            "kind": {"type": "string", "enum": ["deploy", "sim", "sim-car", "replay"]},
            "config": {"type": "object"},
        },
        ["kind", "config"],
    ),
    "taps.BodyState": _obj(
        "taps.BodyState",
        {
            "tick": _TICK,
            "episode": _EPISODE,
            "active": {
                "type": "boolean",
                "description": "the scenario clock runs (supervisor ACTIVE / sim step)",
            },
            "sensors": _arr(17, "z, theta, phi, rates, accelerations, actuator positions and speeds (SI)"),
            "complete": {"type": "boolean", "description": "all sensor frames of this period arrived"},
            "x": _arr(22, "true state (sim and HIL car only)"),
            "y": _arr(6, "outputs z, z_ddot, theta, theta_ddot, phi, phi_ddot (sim and HIL car only)"),
        },
        ["tick", "sensors"],
    ),
    "taps.Reference": _obj(
        "taps.Reference",
        {"tick": _TICK, "episode": _EPISODE, "y_d": _arr(6, "reference y_d")},
        ["tick", "y_d"],
    ),
    "taps.EstimatedState": _obj(
        "taps.EstimatedState",
        {
            "tick": _TICK,
            "episode": _EPISODE,
            "x": _arr(22, "estimated state"),
            "road": _arr(4, "estimated road under the wheels, m"),
            "road_preview": {
                "type": "array",
                "items": {"type": ["number", "null"]},
                "description": "sim only: the env's road preview, (H+1)*4 row-major",
            },
        },
        ["tick", "x"],
    ),
    "taps.AgentCommand": _obj(
        "taps.AgentCommand",
        {
            "tick": _TICK,
            "episode": _EPISODE,
            "action": _arr(4, "the agent's action (demand / travel limit)"),
            "u": _arr(4, "actuator extension demand u, m"),
            "v_desired": _arr(4, "actuator speed the LPF reaches under u, m/s"),
            "ok": {"type": "boolean"},
            "compute_s": {"type": "number"},
        },
        ["tick", "u"],
    ),
    "taps.SupervisedCommand": _obj(
        "taps.SupervisedCommand",
        {
            "tick": _TICK,
            "episode": _EPISODE,
            "mode": {"type": "string", "enum": ["SAFE", "ACTIVE"]},
            "state": {"type": "string", "enum": ["INIT", "STANDBY", "ACTIVE", "FAULT", "ESTOP"]},
            "fault": {"type": "string"},
            "v": _arr(4, "actuator speed command sent, m/s (after quantization)"),
            "u_applied": _arr(4, "the demand equivalent to v on the LPF model, m"),
            "limited": {"type": "boolean"},
        },
        ["tick", "mode", "state", "v"],
    ),
    "taps.CanFrame": _obj(
        "taps.CanFrame",
        {
            "dir": {"type": "string", "enum": ["rx", "tx"]},
            "id": {"type": "integer"},
            "name": {"type": ["string", "null"]},
            "data": {"type": "string", "description": "payload, hex"},
            "bus_time": {"type": "number", "description": "the interface's timestamp, s"},
        },
        ["dir", "id", "data"],
    ),
    "taps.Timing": _obj(
        "taps.Timing",
        {
            "tick": _TICK,
            "period_s": {"type": ["number", "null"]},
            "latency_s": {"type": ["number", "null"]},
            "exec_s": {"type": "number"},
            "complete": {"type": "boolean"},
            "window_offset_s": {
                "type": ["number", "null"],
                "description": "sensor set arrival - window start",
            },
            "queue_s": {"type": ["number", "null"], "description": "arrival to the loop taking the frame"},
        },
        ["tick"],
    ),
    "foxglove.Log": {
        "$schema": "http://json-schema.org/draft-07/schema#",
        "title": "foxglove.Log",
        "description": "A log message",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "level": {"type": "integer", "description": "1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL"},
            "message": {"type": "string"},
            "name": {"type": "string"},
            "file": {"type": "string"},
            "line": {"type": "integer", "minimum": 0},
        },
    },
    "foxglove.PoseInFrame": {
        "$schema": "http://json-schema.org/draft-07/schema#",
        "title": "foxglove.PoseInFrame",
        "description": "A timestamped pose for an object or reference frame in 3D space",
        "type": "object",
        "properties": {
            "timestamp": _TIME,
            "frame_id": {"type": "string"},
            "pose": {
                "type": "object",
                "properties": {
                    "position": {
                        "type": "object",
                        "properties": {
                            "x": {"type": "number"},
                            "y": {"type": "number"},
                            "z": {"type": "number"},
                        },
                    },
                    "orientation": {
                        "type": "object",
                        "properties": {
                            "x": {"type": "number"},
                            "y": {"type": "number"},
                            "z": {"type": "number"},
                            "w": {"type": "number"},
                        },
                    },
                },
            },
        },
    },
}

TOPICS: dict[str, str] = {
    "/session": "taps.Session",
    "/body/state": "taps.BodyState",
    "/reference": "taps.Reference",
    "/estimate": "taps.EstimatedState",
    "/command/agent": "taps.AgentCommand",
    "/command/supervised": "taps.SupervisedCommand",
    "/can/frames": "taps.CanFrame",
    "/supervisor/events": "foxglove.Log",
    "/attitude": "foxglove.PoseInFrame",
    "/timing": "taps.Timing",
}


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

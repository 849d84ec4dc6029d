"""``taps replay LOG --agent NAME``: what would another agent have commanded on a logged session?

The replay re-runs the host pipeline (receive checks, estimator, agent, supervisor)
on the logged sensor stream, on a clock set to the logged times:

- a deploy session: every logged received CAN frame goes through decode and the
  supervisor's receive checks at its logged time, so CRC, counter and timeout
  decisions are reproduced; the operator's arm is replayed where the log armed;
- a sim recording (``taps record``): each step's sensors are encoded into frames.

The estimator's time update uses the demand the car actually received (from the
log), so every agent sees the same estimate the logged session had. The report
gives the difference between the replayed and the logged agent command and
supervised command, and the violations: logged or replayed supervised commands
outside the limits (``check_outputs``) and faults the replayed supervisor raised.
A nominal log replayed with its own agent has zero violations and zero difference
(up to float rounding).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import can
import numpy as np

from taps_gym.deploy.host import HostConfig, HostPipeline
from taps_gym.deploy.mcaplog import LogData, read_log
from taps_gym.deploy.supervisor import Fault, Mode, Output, State, check_outputs
from taps_gym.errors import ConfigError

__all__ = ["ReplayReport", "replay"]


@dataclass
class ReplayReport:
    log: str
    kind: str
    agent: str
    logged_agent: str
    episodes: int = 0
    ticks: int = 0
    active_logged: int = 0
    active_replay: int = 0
    u_diff_rms: float = 0.0
    u_diff_max: float = 0.0
    v_diff_rms: float = 0.0
    v_diff_max: float = 0.0
    state_mismatches: int = 0
    limited_logged: int = 0
    limited_replay: int = 0
    violations_logged: list[str] = field(default_factory=list)
    violations_replay: list[str] = field(default_factory=list)
    replay_faults: list[str] = field(default_factory=list)
    truncated: bool = False

    @property
    def violations(self) -> int:
        return len(self.violations_logged) + len(self.violations_replay) + len(self.replay_faults)

    def to_dict(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["violations"] = self.violations
        return d


class _Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _arr(v: Any) -> np.ndarray:
    return np.array([np.nan if x is None else x for x in v], dtype=np.float64)


def _outputs(msgs: list[tuple[int, dict[str, Any]]]) -> list[Output]:
    return [
        Output(Mode[m["mode"]], _arr(m["v"]), State[m["state"]], Fault.NONE, bool(m.get("limited")), 0)
        for _, m in msgs
    ]


def replay(path: str | Path, agent: str, *, sim_input: str = "state", **host_overrides: Any) -> ReplayReport:
    """Replay ``path`` with ``agent``; see the module docstring.

    ``sim_input`` (sim recordings only): ``"state"`` gives the agent the logged true state and
    road preview, the env's own observation (the same agent then reproduces its commands);
    ``"estimator"`` gives it the deploy estimator's view of the logged sensors.
    """
    if sim_input not in ("state", "estimator"):
        raise ConfigError(f"invalid value for `sim_input`: {sim_input!r} (allowed: state, estimator)")
    data = read_log(path)
    session = data.session
    if not session:
        raise ConfigError(f"{path}: no /session message: not a taps-gym MCAP log")
    kind = session["kind"]
    conf = session["config"]
    rep = ReplayReport(str(path), kind, agent, str(conf.get("agent", "?")), truncated=data.truncated)
    if kind == "deploy":
        _replay_deploy(data, conf, agent, host_overrides, rep)
    elif kind == "sim":
        _replay_sim(data, conf, agent, host_overrides, rep, sim_input)
    else:
        raise ConfigError(f"{path}: cannot replay a {kind!r} log (allowed: deploy, sim)")
    return rep


def _host_config(conf: dict[str, Any], agent: str, overrides: dict[str, Any]) -> HostConfig:
    names = {f.name for f in fields(HostConfig)}
    kw = {k: v for k, v in conf.items() if k in names}
    kw.update(overrides)
    kw["agent"] = agent
    return HostConfig(**kw)


def _finish(rep: ReplayReport, du: list[np.ndarray], dv: list[np.ndarray]) -> None:
    if du:
        a = np.concatenate(du)
        a = a[np.isfinite(a)]
        if a.size:
            rep.u_diff_rms, rep.u_diff_max = float(np.sqrt(np.mean(a**2))), float(np.abs(a).max())
    if dv:
        b = np.concatenate(dv)
        b = b[np.isfinite(b)]
        if b.size:
            rep.v_diff_rms, rep.v_diff_max = float(np.sqrt(np.mean(b**2))), float(np.abs(b).max())


def _replay_deploy(
    data: LogData, conf: dict[str, Any], agent: str, overrides: dict[str, Any], rep: ReplayReport
) -> None:
    clock = _Clock()
    host = HostPipeline(_host_config(conf, agent, overrides), clock)
    v_max, max_step = host.sup_config.v_max, host.sup_config.max_step
    sup_msgs = data["/command/supervised"]
    agent_msgs = {m["tick"]: m for _, m in data["/command/agent"]}
    timing = {m["tick"]: m for _, m in data["/timing"]}
    rx = [(t, m) for t, m in data["/can/frames"] if m["dir"] == "rx"]
    logged = _outputs(sup_msgs)
    rep.violations_logged = check_outputs(logged, v_max, max_step)
    rep.limited_logged = sum(o.limited for o in logged)
    rep.active_logged = sum(o.state == State.ACTIVE for o in logged)
    t0 = min([t for t, _ in rx] + [t for t, _ in sup_msgs] or [0])
    replayed: list[Output] = []
    du, dv = [], []
    i = 0
    for t_ns, m in sup_msgs:
        tick = m["tick"]
        while i < len(rx) and rx[i][0] <= t_ns:
            ft, f = rx[i]
            clock.t = (ft - t0) * 1e-9
            msg = can.Message(
                arbitration_id=f["id"],
                data=bytes.fromhex(f["data"]),
                is_extended_id=False,
                timestamp=f.get("bus_time", 0.0),
            )
            host.on_message(msg, clock.t)
            i += 1
        if State[m["state"]] == State.ACTIVE and host.sup.state == State.STANDBY:
            host.sup.arm()
        clock.t = (t_ns - t0) * 1e-9
        exec_s = float(timing.get(tick, {}).get("exec_s", 0.0))
        res = host.tick(clock.t - exec_s, applied=_arr(m["u_applied"]))
        replayed.append(res.output)
        rep.ticks += 1
        rep.state_mismatches += int(res.output.state.name != m["state"])
        logged_agent = agent_msgs.get(tick)
        if logged_agent is not None and res.u is not None:
            du.append(res.u - _arr(logged_agent["u"]))
        dv.append(res.v_sent - _arr(m["v"]))
    rep.episodes = 1
    rep.active_replay = sum(o.state == State.ACTIVE for o in replayed)
    rep.limited_replay = host.sup.limited_count
    rep.violations_replay = check_outputs(replayed, v_max, max_step)
    rep.replay_faults = [
        e.message() for e in host.sup.events if e.new in (State.FAULT, State.ESTOP) and e.old != e.new
    ]
    _finish(rep, du, dv)


def _replay_sim(
    data: LogData,
    conf: dict[str, Any],
    agent: str,
    overrides: dict[str, Any],
    rep: ReplayReport,
    sim_input: str,
) -> None:
    episodes = conf.get("episodes", [])
    by_ep: dict[int, dict[str, list[dict[str, Any]]]] = {}
    for topic in ("/body/state", "/estimate", "/command/agent", "/command/supervised"):
        for _, m in data[topic]:
            by_ep.setdefault(int(m.get("episode", 0)), {}).setdefault(topic, []).append(m)
    du, dv = [], []
    for ep in episodes:
        msgs = by_ep.get(int(ep["episode"]))
        if not msgs:
            continue
        env = dict(ep["env"])
        _road, _, reference = str(env.pop("scenario")).partition("/")
        hc = {
            "reference": reference or "zero",
            "reference_options": env.get("reference_options"),
            "preset": env.get("preset", "default"),
            "params": env.get("params"),
            "dt": env.get("dt", 0.01),
            "duration": env.get("duration", 15.0),
            "preview_steps": env.get("preview_steps", 20),
            "v_max": 0.5,  # the env has no speed supervisor: replay checks against the DBC range
            "a_max": 1e6,
            "frozen_frames": 1 << 30,  # sim sensors are noise-free: a car at rest is bit-constant
        }
        clock = _Clock()
        host = HostPipeline(_host_config(hc, agent, overrides), clock)
        dt = host.dt
        bodies, agents, sups = (
            msgs["/body/state"],
            msgs.get("/command/agent", []),
            msgs.get("/command/supervised", []),
        )
        estimates = msgs.get("/estimate", [])
        rows = host.layout["road"].shape[0]
        # Prime: one period at the initial state (INIT → STANDBY), arm, then the logged steps.
        clock.t = -dt
        for f in host.codec.sensor_frames(_arr(bodies[0]["sensors"])):
            host.on_message(f, clock.t)
        host.tick(clock.t, applied=np.zeros(4))
        host.sup.arm()
        clock.t = 0.0
        replayed: list[Output] = []
        for k, body in enumerate(bodies):
            clock.t = k * dt
            for f in host.codec.sensor_frames(_arr(body["sensors"])):
                host.on_message(f, clock.t)
            applied = _arr(sups[k]["u_applied"]) if k < len(sups) else np.zeros(4)
            est = estimates[k] if k < len(estimates) else {}
            if sim_input == "state" and "x" in body and len(est.get("road_preview", ())) == rows * 4:
                preview = _arr(est["road_preview"]).reshape(rows, 4)
                res = host.tick(clock.t, applied=applied, state=_arr(body["x"]), road=preview)
            else:
                res = host.tick(clock.t, applied=applied)
            replayed.append(res.output)
            rep.ticks += 1
            if k < len(agents) and res.u is not None:
                du.append(res.u - _arr(agents[k]["u"]))
            if k < len(sups):
                dv.append(res.v_sent - np.clip(_arr(sups[k]["v"]), -0.5, 0.5))
        rep.episodes += 1
        rep.active_logged += len(sups)
        rep.active_replay += sum(o.state == State.ACTIVE for o in replayed)
        rep.limited_replay += host.sup.limited_count
        rep.violations_replay += check_outputs(replayed, host.sup_config.v_max, host.sup_config.max_step)
        rep.replay_faults += [
            e.message() for e in host.sup.events if e.new in (State.FAULT, State.ESTOP) and e.old != e.new
        ]
    _finish(rep, du, dv)

"""The paper's real-car tests (§4.2, Tables 12–15) through the deploy path, on the hardware-in-the-loop car.

The paper tested its LQR and MPC on the TAPS vehicle itself: standing still, tracking steps
(Table 12) and T = 2 s sines on roll and pitch (0.1 rad in Table 13, which the actuators could
not follow, 0.05 rad in Table 14), and driving over the single-side sine pavement with a zero
reference (Table 15). We run the same tests the way the car runs them: the ``taps-deploy``
binary (the vehicle computer's runtime: CAN codec, estimator on the sensor frames, agent,
supervisor) against ``taps sim-car`` (the car's ECUs on the nonlinear plant with the
``vehicle`` preset's 0.3 m/s actuator speed limit and sensor noise) over a socketcand hub,
at 100 Hz in real time. The car's true attitude comes back from its MCAP log.

:data:`REALCAR_CASES` lists the tests, :func:`run_realcar` runs them, :func:`analyse`
computes what each table reports, :func:`realcar_markdown` writes the report's section
next to the published numbers (:data:`~taps_gym.paper.data.PAPER_REALCAR_SINE`,
:data:`~taps_gym.paper.data.PAPER_TABLE15`) and checks the paper's statements on ours.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from taps_gym import metrics
from taps_gym.paper.data import AGENT_LABELS, PAPER_REALCAR_SINE, PAPER_TABLE15

__all__ = [
    "CAR_ARGS",
    "REALCAR_CASES",
    "RealCarCase",
    "RealCarResult",
    "RealCarRun",
    "analyse",
    "realcar_markdown",
    "run_realcar",
]

#: The hardware-in-the-loop car: the nonlinear plant with the vehicle preset (its actuator speed limit).
CAR_ARGS = ("--plant", "nonlinear", "--preset", "vehicle")
#: The loop rate of the sessions, Hz (the paper's 10 ms sample time).
RATE = 100.0
#: Columns of the car log's attitude (z, θ, φ) by signal.
COLUMN = {"heave": 0, "pitch": 1, "roll": 2}
#: The step time of Table 12 ("a certain value is tracked at 1 s").
T_STEP = 1.0
#: The band of the stability (settling) time, as a fraction of the step.
SETTLE_BAND = 0.05


@dataclass(frozen=True)
class RealCarCase:
    """One test of §4.2: a reference (``taps-deploy --reference``'s compact form) on a road.

    ``target`` is the stepped signal and its height (Table 12), or the sine amplitude of roll
    and pitch (Tables 13, 14). The metrics use ``window`` (s from the start of ACTIVE control).
    """

    key: str
    table: int
    reference: str
    road: str
    duration: float
    agents: tuple[str, ...]
    window: tuple[float, float]
    signal: str = ""
    target: float = 0.0


def _step(signal: str, height: float) -> RealCarCase:
    theta, phi = (height, 0.0) if signal == "pitch" else (0.0, height)
    return RealCarCase(
        f"step-{signal}-{height:g}", 12, f"step:z=0,theta={theta:g},phi={phi:g},t_step={T_STEP:g}", "flat",
        6.0, ("lqr", "mpc"), (0.0, 6.0), signal, height,
    )  # fmt: skip


def _sine(table: int, amplitude: float) -> RealCarCase:
    return RealCarCase(
        f"sine-{amplitude:g}", table, f"sine:z=0,theta={amplitude:g},phi={amplitude:g},period=2", "flat",
        10.0, ("lqr", "mpc"), (4.0, 10.0), "", amplitude,
    )  # fmt: skip


#: The tests of §4.2 in the paper's order.
REALCAR_CASES: tuple[RealCarCase, ...] = (
    _step("roll", 0.05),
    _step("roll", 0.1),
    _step("pitch", 0.05),
    _step("pitch", 0.1),
    _sine(13, 0.1),
    _sine(14, 0.05),
    RealCarCase("single-side", 15, "zero", "single-side", 10.0, ("passive", "lqr", "mpc"), (2.0, 10.0)),
)


@dataclass
class RealCarRun:
    """One agent on one case: the car's true attitude after each plant step, and both reports."""

    case: RealCarCase
    agent: str
    t: np.ndarray
    y: np.ndarray  # (steps, 3): z, θ, φ
    deploy: dict[str, Any]
    car: dict[str, Any]
    returncodes: tuple[int | None, int | None]

    @property
    def ok(self) -> bool:
        """The session ran to its end without a fault."""
        return self.returncodes[0] == 0 and self.deploy.get("fault") == "NONE" and len(self.t) > 0

    def window(self) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = self.case.window
        m = (self.t >= lo - 1e-9) & (self.t <= hi + 1e-9)
        return self.t[m], self.y[m]


def run_realcar(
    workdir: str | Path | None = None,
    cases: Iterable[RealCarCase] = REALCAR_CASES,
    runtime: str = "rust",
    on_run: Callable[[RealCarCase, str], None] | None = None,
    car_args: Sequence[str] = CAR_ARGS,
    deploy_args: Sequence[str] = (),
) -> list[RealCarRun]:
    """Run each case's agents through ``taps-deploy`` (``runtime="rust"``, or the Python loop)
    against ``taps sim-car`` over a local socketcand hub, one session after another.

    ``car_args`` and ``deploy_args`` are extra command-line arguments of either end (the
    default car: :data:`CAR_ARGS`)."""
    from taps_gym.deploy.harness import car_attitude, run_closed_loop

    runs: list[RealCarRun] = []
    with tempfile.TemporaryDirectory(prefix="taps-realcar-") as tmp:
        work = Path(workdir) if workdir is not None else Path(tmp)
        for case in cases:
            for agent in case.agents:
                if on_run is not None:
                    on_run(case, agent)
                r = run_closed_loop(
                    "socketcand", work, agent=agent, reference=case.reference, road=case.road,
                    duration=case.duration, runtime=runtime, log=False, car_args=tuple(car_args),
                    deploy_args=tuple(deploy_args), rate=RATE,
                    timeout=case.duration + 60.0,
                )  # fmt: skip
                steps = int(r.deploy.get("active_ticks", 0))
                t, y = np.zeros(0), np.zeros((0, 3))
                if r.car_log is not None and r.car_log.exists() and steps > 0:
                    ticks, y = car_attitude(r.car_log, steps)
                    t = ticks / RATE
                runs.append(RealCarRun(case, agent, t, y, r.deploy, r.car, r.returncodes))
    return runs


# --------------------------------------------------------------------------- analysis


@dataclass
class RealCarResult:
    """What the tables report, from :func:`analyse`.

    ``steps[(case key, agent)]`` is the step response of the stepped signal; ``sines[(table,
    agent, signal)]`` the fit; ``rms[agent][signal]`` the RMS on the pavement (Table 15).
    ``failed`` lists the sessions that did not run to their end.
    """

    steps: dict[tuple[str, str], metrics.StepResponse] = field(default_factory=dict)
    step_cases: dict[str, RealCarCase] = field(default_factory=dict)
    sines: dict[tuple[int, str, str], metrics.SineFit] = field(default_factory=dict)
    sine_targets: dict[int, float] = field(default_factory=dict)
    rms: dict[str, dict[str, float]] = field(default_factory=dict)
    failed: list[str] = field(default_factory=list)
    saturated_speed: dict[tuple[str, str], int] = field(default_factory=dict)

    def reduction(self, agent: str, signal: str) -> float:
        """Table 15's reduction (%) of the RMS against the passive car's."""
        return 100.0 * metrics.reduction(self.rms[agent][signal], self.rms["passive"][signal])


def lag(fit: metrics.SineFit) -> float:
    """The delay (s) of ``A sin(ωt + φ)`` behind the reference ``sin(ωt)``: −φ/ω with φ in (−π, π],
    so within half a period; negative is a lead (a controller that previews the reference can lead it)."""
    return -metrics.wrap_phase(fit.phase) / fit.omega


def analyse(runs: Iterable[RealCarRun]) -> RealCarResult:
    """The tables' metrics of each run (its case says which)."""
    out = RealCarResult()
    for r in runs:
        c = r.case
        out.saturated_speed[(c.key, r.agent)] = int(r.car.get("saturated_speed", 0) or 0)
        if not r.ok:
            out.failed.append(f"{c.key}/{r.agent} (exit {r.returncodes[0]}, fault {r.deploy.get('fault')})")
            continue
        t, y = r.window()
        if c.table == 12:
            out.step_cases[c.key] = c
            out.steps[(c.key, r.agent)] = metrics.step_response(
                t, y[:, COLUMN[c.signal]], c.target, t_step=T_STEP, band=SETTLE_BAND
            )
        elif c.table in (13, 14):
            out.sine_targets[c.table] = c.target
            for sig in ("roll", "pitch"):
                out.sines[(c.table, r.agent, sig)] = metrics.sine_fit(t, y[:, COLUMN[sig]])
        else:
            out.rms.setdefault(r.agent, {})
            for sig in ("roll", "pitch"):
                out.rms[r.agent][sig] = float(metrics.rms(y[:, COLUMN[sig]]))
    return out


# --------------------------------------------------------------------------- the report


def _md(head: list[str], rows: Iterable[list[str]]) -> list[str]:
    return [
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
        *("| " + " | ".join(r) + " |" for r in rows),
    ]


def _yes(ok: bool) -> str:
    return "yes" if ok else "**no**"


def step_rows(res: RealCarResult) -> list[list[str]]:
    """Table 12: per case and agent, the stable value, overshoot and stability time."""
    rows = []
    for key, case in res.step_cases.items():
        for agent in case.agents:
            s = res.steps.get((key, agent))
            if s is None:
                continue
            settle = "never" if math.isinf(s.settling_time) else f"{s.settling_time:.2f}"
            rows.append([
                f"{case.signal} {case.target:g} rad", AGENT_LABELS[agent], f"{s.final_value:.4f}",
                f"{s.overshoot_pct:.1f}", settle,
            ])  # fmt: skip
    return rows


def sine_rows(res: RealCarResult, table: int) -> list[list[str]]:
    """Tables 13 and 14: ours and the paper's fit per agent and signal."""
    key = f"table{table}"
    rows = []
    for agent in ("lqr", "mpc"):
        for sig in ("roll", "pitch"):
            f = res.sines.get((table, agent, sig))
            if f is None:
                continue
            pa, pp, pw, psse = PAPER_REALCAR_SINE[key][agent][sig]
            paper_lag = -pp / pw
            rows.append([
                f"{AGENT_LABELS[agent]} {sig}", f"{f.amplitude:.4f}", f"{pa:.4f}", f"{lag(f):.3f}",
                f"{paper_lag:.3f}", f"{f.omega:.3f}", f"{pw:.3f}", f"{f.sse:.2g}", f"{psse:.2g}",
            ])  # fmt: skip
    return rows


def rms_rows(res: RealCarResult) -> list[list[str]]:
    """Table 15: ours and the paper's RMS and reduction per agent and signal."""
    rows = []
    for agent in ("passive", "lqr", "mpc"):
        for sig in ("roll", "pitch"):
            if sig not in res.rms.get(agent, {}):
                continue
            ours, paper = res.rms[agent][sig], PAPER_TABLE15[agent][sig]
            if agent == "passive":
                red, pred = "", ""
            else:
                red = f"{res.reduction(agent, sig):.1f}"
                pred = f"{100 * metrics.reduction(paper, PAPER_TABLE15['passive'][sig]):.1f}"
            rows.append([f"{AGENT_LABELS[agent]} {sig}", f"{ours:.4f}", f"{paper:.4f}", red, pred])
    return rows


STEP_HEAD = [
    "step",
    "agent",
    "stable value [rad]",
    "overshoot [%]",
    f"stability time [s, ±{SETTLE_BAND:.0%}]",
]
SINE_HEAD = ["agent, signal", "A ours", "A paper", "lag ours [s] (< 0: lead)", "lag paper [s]", "ω ours", "ω paper",
             "SSE ours", "SSE paper"]  # fmt: skip
RMS_HEAD = ["agent, signal", "RMS ours [rad]", "RMS paper [rad]", "reduction ours [%]", "reduction paper [%]"]


@dataclass(frozen=True)
class RealCarStatement:
    """One statement of §4.2's prose, with our numbers and whether they agree."""

    table: int
    paper: str
    ours: str
    agrees: bool | None


def statements(res: RealCarResult) -> list[RealCarStatement]:
    """The paper's §4.2 conclusions, checked on our runs."""
    out: list[RealCarStatement] = []
    keys = list(res.step_cases)
    both = [k for k in keys if (k, "lqr") in res.steps and (k, "mpc") in res.steps]
    if both:

        def count(pred: Callable[[metrics.StepResponse, metrics.StepResponse], bool]) -> int:
            return sum(pred(res.steps[(k, "mpc")], res.steps[(k, "lqr")]) for k in both)

        n = len(both)
        over = count(lambda m, q: m.overshoot_pct < q.overshoot_pct)
        settle = count(lambda m, q: m.settling_time < q.settling_time)
        stable = sum(
            abs(res.steps[(k, "lqr")].final_value - res.step_cases[k].target)
            < abs(res.steps[(k, "mpc")].final_value - res.step_cases[k].target)
            for k in both
        )
        out.append(RealCarStatement(12, "MPC has the smaller overshoot than LQR", f"in {over} of {n} steps",
                                    over == n))  # fmt: skip
        out.append(RealCarStatement(12, "MPC has the shorter stability time than LQR", f"in {settle} of {n} steps",
                                    settle == n))  # fmt: skip
        out.append(RealCarStatement(12, "LQR has the better stable value", f"in {stable} of {n} steps",
                                    stable == n))  # fmt: skip
    for table in (13, 14):
        fits = {(a, s): res.sines.get((table, a, s)) for a in ("lqr", "mpc") for s in ("roll", "pitch")}
        if any(f is None for f in fits.values()):
            continue
        target = res.sine_targets[table]
        amp = {k: f.amplitude for k, f in fits.items() if f is not None}
        lags = {k: lag(f) for k, f in fits.items() if f is not None}
        amps = ", ".join(f"{AGENT_LABELS[a]} {s} {v:.4f}" for (a, s), v in amp.items())
        if table == 13:
            reached = max(amp.values())
            out.append(RealCarStatement(13, f"the {target:g} rad, T = 2 s sine cannot be reached",
                                        f"largest amplitude {reached:.4f} rad ({reached / target:.0%})",
                                        reached < 0.9 * target))  # fmt: skip
            mean_lag = float(np.mean(list(lags.values())))
            out.append(RealCarStatement(13, "the curves lag by about 0.5 s", f"mean lag {mean_lag:.2f} s",
                                        0.3 <= mean_lag <= 0.7))  # fmt: skip
            lqr_later = all(lags[("lqr", s)] > lags[("mpc", s)] for s in ("roll", "pitch"))
            out.append(RealCarStatement(
                13, "the LQR lags more than the MPC",
                ", ".join(f"{s}: LQR {lags[('lqr', s)]:.2f} s, MPC {lags[('mpc', s)]:.2f} s" for s in ("roll", "pitch")),
                lqr_later,
            ))  # fmt: skip
            roll_better = all(amp[(a, "roll")] > amp[(a, "pitch")] for a in ("lqr", "mpc"))
            out.append(RealCarStatement(13, "roll is tracked slightly better than pitch", amps, roll_better))
        else:
            tracked = min(amp.values())
            out.append(RealCarStatement(14, f"at {target:g} rad both controllers track the sine",
                                        f"smallest amplitude {tracked:.4f} rad ({tracked / target:.0%})",
                                        tracked >= 0.75 * target))  # fmt: skip
            if fits13 := [res.sines.get((13, a, s)) for a in ("lqr", "mpc") for s in ("roll", "pitch")]:
                if all(f is not None for f in fits13):
                    lag13 = float(np.mean([lag(f) for f in fits13 if f is not None]))
                    lag14 = float(np.mean(list(lags.values())))
                    out.append(RealCarStatement(14, "the lag is smaller than at 0.1 rad",
                                                f"mean lag {lag14:.2f} s against {lag13:.2f} s", lag14 < lag13))  # fmt: skip
        lqr_amp = all(
            abs(amp[("lqr", s)] - target) <= abs(amp[("mpc", s)] - target) for s in ("roll", "pitch")
        )
        out.append(RealCarStatement(table, "the LQR's amplitude is the better one", amps, lqr_amp))
    if {"passive", "lqr", "mpc"} <= set(res.rms):
        reds = {(a, s): res.reduction(a, s) for a in ("lqr", "mpc") for s in ("roll", "pitch")}
        text = ", ".join(f"{AGENT_LABELS[a]} {s} {v:.1f}%" for (a, s), v in reds.items())
        out.append(RealCarStatement(15, "both controllers reduce the RMS of roll and pitch", text,
                                    all(v > 0 for v in reds.values())))  # fmt: skip
        out.append(RealCarStatement(15, "MPC reduces both more than LQR", text,
                                    all(reds[("mpc", s)] > reds[("lqr", s)] for s in ("roll", "pitch"))))  # fmt: skip
    return out


def _beats_paper(res: RealCarResult) -> list[str]:
    """Where our controllers do better than the car's measured numbers (the report's verdicts)."""
    lines = []
    for table in (13, 14):
        target = res.sine_targets.get(table)
        if target is None:
            continue
        for agent in ("lqr", "mpc"):
            for sig in ("roll", "pitch"):
                f = res.sines.get((table, agent, sig))
                if f is None:
                    continue
                pa, pp, pw, _ = PAPER_REALCAR_SINE[f"table{table}"][agent][sig]
                closer = abs(f.amplitude - target) < abs(pa - target)
                sooner = lag(f) < -pp / pw
                lines.append(
                    f"Table {table}, {AGENT_LABELS[agent]} {sig}: amplitude {f.amplitude:.4f} against the car's "
                    f"{pa:.4f} ({'closer to' if closer else 'further from'} {target:g}), lag {lag(f):.2f} s "
                    f"against {-pp / pw:.2f} s ({'shorter' if sooner else 'longer'})."
                )
    if {"passive", "lqr", "mpc"} <= set(res.rms):
        for agent in ("lqr", "mpc"):
            for sig in ("roll", "pitch"):
                ours = res.reduction(agent, sig)
                paper = 100 * metrics.reduction(PAPER_TABLE15[agent][sig], PAPER_TABLE15["passive"][sig])
                lines.append(
                    f"Table 15, {AGENT_LABELS[agent]} {sig}: reduction {ours:.1f}% against the car's {paper:.1f}% "
                    f"({'better' if ours > paper else 'worse'}); RMS {res.rms[agent][sig]:.4f} against "
                    f"{PAPER_TABLE15[agent][sig]:.4f} rad."
                )
    return lines


def realcar_markdown(res: RealCarResult, runtime: str = "rust", wall_s: float | None = None) -> str:
    """The report's §4.2 section: our hardware-in-the-loop numbers next to the car's."""
    L = ["## The real-car tests (§4.2, Tables 12–15) through the deploy path", ""]
    host = (
        "the `taps-deploy` binary"
        if runtime == "rust"
        else "the Python deploy loop (`taps deploy --runtime python`)"
    )
    L.append(
        f"Run by `taps paper --real-car`: {host} against `taps sim-car` over a socketcand hub on 127.0.0.1, "
        "in real time at 100 Hz: sensor frames, the steady-state Kalman estimator, the agent, the supervisor "
        "(speed and rate limits) and SUSP_CMD frames, as on the car. The car is the nonlinear plant "
        "(`--plant nonlinear`: gravity, stroke end stops, actuator acceleration limit) with the `vehicle` "
        "preset's 0.3 m/s actuator speed limit and the default sensor noise. The agents are the deploy "
        "defaults, built from the model: `lqr` (frozen) and `mpc` (horizon 20, speed and travel constraints). "
        "Numbers are the car's true attitude, from its log, one session each."
    )
    L.append("")
    if wall_s is not None:
        L.append(f"Wall time of these sessions: {wall_s:.0f} s.")
        L.append("")
    if res.failed:
        L.append("**Sessions that did not run to their end:** " + ", ".join(res.failed) + ".")
        L.append("")
    if res.steps:
        L.append("### Table 12: steps in the stationary state")
        L.append("")
        L.append(
            f"A step of roll or pitch at t = {T_STEP:g} s, over {next(iter(res.step_cases.values())).duration:g} s. "
            "The text keeps only the table's title, so there are no published numbers to set ours against; "
            "the paper's statements about it are checked below. Stable value: the mean of the last 10%; "
            f"overshoot in % of the step; stability time: the last exit from ±{SETTLE_BAND:.0%} of the step."
        )
        L.append("")
        L += _md(STEP_HEAD, step_rows(res))
        L.append("")
    for table, what in ((13, "the 0.1 rad sine"), (14, "the reduced 0.05 rad sine")):
        rows = sine_rows(res, table)
        if rows:
            L.append(f"### Table {table}: {what}, T = 2 s, roll and pitch together")
            L.append("")
            L.append(
                "y ≈ A sin(ωt + φ) + d fitted (`metrics.sine_fit`, ω free) over 4–10 s of ACTIVE control; lag = −φ/ω "
                "behind the reference sin(ωt). The paper's lag is read the same way from its φ (its time origin "
                "may differ from ours). SSE sums over different records, so only its order compares."
            )
            L.append("")
            L += _md(SINE_HEAD, rows)
            L.append("")
    if res.rms:
        L.append("### Table 15: the single-side sine pavement, reference 0")
        L.append("")
        L.append("RMS of roll and pitch over 2–10 s; reduction = 1 − RMS/RMS_passive.")
        L.append("")
        L += _md(RMS_HEAD, rms_rows(res))
        L.append("")
    st = statements(res)
    if st:
        L.append("### The paper's statements on our runs")
        L.append("")
        L += _md(
            ["table", "paper", "ours", "agrees"],
            ([str(s.table), s.paper, s.ours, _yes(bool(s.agrees))] for s in st),
        )
        L.append("")
    beats = _beats_paper(res)
    if beats:
        L.append("### Ours against the car's measurements")
        L.append("")
        L += [f"- {b}" for b in beats]
        L.append("")
    L.append("### Why they differ")
    L.append("")
    L += [f"- {p}" for p in _explanations(res)]
    return "\n".join(L).rstrip() + "\n"


def _span(values: Sequence[float]) -> str:
    """``0.28–0.31``, or one number when both ends print the same."""
    lo, hi = f"{min(values):.2f}", f"{max(values):.2f}"
    return lo if lo == hi else f"{lo}–{hi}"


def corner_speed(theta: float, phi: float, omega: float, params: dict[str, Any]) -> float:
    """The kinematic peak corner speed ω(θ̂·a + φ̂·B/2) of a roll-and-pitch sine (docs/model.md §5)."""
    return omega * (theta * max(params["a"], params["b"]) + phi * max(params["b_f"], params["b_r"]) / 2)


def _explanations(res: RealCarResult) -> list[str]:
    """The causes of the differences, with the numbers that show them."""
    from taps_gym.model import linear_system

    params = dict(linear_system(dt=0.01, preset="vehicle").params)
    v_max = float(params["speed_limit"])
    out = []
    fits13 = {
        (a, s): res.sines[(13, a, s)]
        for a in ("lqr", "mpc")
        for s in ("roll", "pitch")
        if (13, a, s) in res.sines
    }
    if fits13:
        w = math.pi
        p13 = PAPER_REALCAR_SINE["table13"]
        car = [corner_speed(p13[a]["pitch"][0], p13[a]["roll"][0], w, params) for a in ("lqr", "mpc")]
        ours = [
            corner_speed(fits13[(a, "pitch")].amplitude, fits13[(a, "roll")].amplitude, w, params)
            for a in ("lqr", "mpc")
            if (a, "pitch") in fits13 and (a, "roll") in fits13
        ]
        out.append(
            f"**The 0.1 rad sine gets further on our car than on the real one.** The `vehicle` preset's "
            f"{v_max:g} m/s limit was set from Table 13 by kinematics (docs/model.md §5): the car's amplitudes "
            f"need a peak corner speed ω(θ̂·a + φ̂·B/2) of {_span(car)} m/s. Ours reach amplitudes "
            f"whose kinematic corner speed is {_span(ours)} m/s, more than the limit the "
            "actuators held: the passive spring and tyre in series with each actuator add body motion that the "
            "kinematic estimate leaves out. Either the car's actuators were slower than 0.3 m/s under load, or "
            "their delay (below) cost amplitude as well as phase."
        )
    out.append(
        "**No actuator dead time, backlash or compliance.** The car's curves lag by about 0.5 s; the paper blames "
        "'the delay and limitations of the actuator' and stability times 'much higher than in simulation'. Our "
        "car's actuator is the paper's own second-order low-pass model with the speed limit, and the CAN path adds "
        "one period, so our lags and stability times are lower bounds on the car's. The robustness track "
        "(dead time 0–30 ms) is where a controller is tested against delay."
    )
    leads = {k: lag(f) for k, f in res.sines.items() if k[1] == "mpc" and lag(f) < 0}
    if leads:
        (table, _, sig), v = min(leads.items(), key=lambda kv: kv[1])
        out.append(
            f"**Our MPC previews the reference.** It plans over y_d 20 steps (0.2 s) ahead (the frozen LQR holds "
            f"y_d(k+1) instead), and on the sines it can lead them: {-v * 1000:.0f} ms ahead on {sig} in Table {table}. The car's "
            "MPC lagged by a quarter to half a second, so its prediction did not use the known reference "
            "ahead the same way, or the actuator delay ate the preview."
        )
    sat = {k: v for k, v in res.saturated_speed.items() if v > 0}
    if sat:
        worst = max(sat, key=lambda k: sat[k])
        out.append(
            f"**Speed saturation is what limits the large references.** The car counted actuator-steps at the "
            f"speed limit in {len(sat)} of {len(res.saturated_speed)} sessions, most in {worst[0]} with "
            f"{AGENT_LABELS[worst[1]]} ({sat[worst]})."
        )
    if res.rms.get("passive"):
        p = res.rms["passive"]
        out.append(
            f"**The pavement.** Our single-side road is the paper's §4.1 sine (0.05 m, 0.75 s period at 1 m/s) "
            f"under the left track. Its passive RMS, roll {p['roll']:.4f} and pitch {p['pitch']:.4f} rad, "
            f"differs from the car's {PAPER_TABLE15['passive']['roll']:.4f} and "
            f"{PAPER_TABLE15['passive']['pitch']:.4f}: the real pavement's height, length and speed are not given. "
            "The reductions compare better than the absolute RMS values."
        )
    out.append(
        "**Our controllers know the plant.** Both are built from the same linear model that the car's plant "
        "extends (the nonlinear terms aside), with the sensor noise the estimator assumes. On the real car "
        "the model error and the unmodelled delays cost both controllers; where ours beat the car's numbers "
        "above, it is under these assumptions."
    )
    return out

"""The paper's published numbers as data (Jia et al., §4.1: Tables 2–11, Figs. 11–21).

:data:`PAPER_TABLES` holds Tables 2–10, transcribed from the paper's text. A cell the
text does not give is ``None`` (Table 2's numbers and most of Table 4's did not survive
the text extraction). :data:`PAPER_TABLE11` is Table 11 (Simscape). The report's prose
reads its numbers from here (:func:`paper_cell`), never retypes them.

Symbols: the paper's D_V (vertical displacement) is our heave z, A_R (roll angle)
is φ and A_P (pitch angle) is θ.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

from taps_gym import metrics

Cell = float | None

#: The paper's symbol of each signal.
SYMBOLS = {"heave": "D_V", "roll": "A_R", "pitch": "A_P"}
#: Signal → (paper symbol, column of y = [z, z̈, θ, θ̈, φ, φ̈], unit), in the paper's row order.
SIGNALS: dict[str, tuple[str, int, str]] = {s: (SYMBOLS[s], *metrics.SIGNALS[s]) for s in metrics.SIGNALS}
AGENTS = ("passive", "lqr", "mpc")
AGENT_LABELS = {"passive": "Passive", "lqr": "LQR", "mpc": "MPC"}


# --------------------------------------------------------------------------- the paper's values


@dataclass(frozen=True)
class PaperTable:
    """One table of the paper: its case, the metrics it reports and the published cells.

    ``values[agent][signal][metric]`` is the published number (SI units; phases in rad,
    percentages in %), or ``None`` where the paper's text does not give it.
    """

    key: str
    number: int | None
    scenario: str
    title: str
    figure: int
    metrics: tuple[str, ...]
    values: dict[str, dict[str, dict[str, Cell]]]
    note: str = ""

    @property
    def agents(self) -> tuple[str, ...]:
        return tuple(self.values)

    def signals(self, agent: str) -> tuple[str, ...]:
        return tuple(self.values[agent])

    @property
    def label(self) -> str:
        return f"Table {self.number}" if self.number is not None else f"Fig. {self.figure}"


def _rows(metric_names: tuple[str, ...], **rows: tuple[Cell, ...]) -> dict[str, dict[str, Cell]]:
    """``heave=(a, b, ...)`` → ``{"heave": {metric: value}}``."""
    return {sig: dict(zip(metric_names, vals, strict=True)) for sig, vals in rows.items()}


def _blank(metric_names: tuple[str, ...], signals: Iterable[str]) -> dict[str, dict[str, Cell]]:
    return {sig: dict.fromkeys(metric_names) for sig in signals}


_PI = math.pi
_STEP = ("final", "overshoot", "settling")
_SINE = ("A", "phase", "omega", "sse")
_ALL3 = ("heave", "roll", "pitch")
_T4 = ("A", "phase", "omega", "sse", "reduction")
_T6 = ("A", "phase", "dphase", "omega", "offset", "sse")
_T9 = ("rms", "reduction")
_ROADSTEP = ("final", "overshoot", "settling", "rmse")

# The phases of Tables 3, 5, 8 and 10 are printed with one "π" per row, which the ω column
# needs (the references are sin(πt)); so the φ column is read as plain radians.
PAPER_TABLES: dict[str, PaperTable] = {
    "table2": PaperTable(
        "table2", 2, "flat/step",
        "Stability value, overshoot and settling time tracking the step, stationary",
        11, _STEP,
        {"lqr": _blank(_STEP, _ALL3), "mpc": _blank(_STEP, _ALL3)},
        note="The text keeps Table 2's header and footnote only; its numbers are not in it. "
        "It says the LQR reacts faster and the MPC overshoots less in heave.",
    ),
    "table3": PaperTable(
        "table3", 3, "flat/sine",
        "Sine fit tracking the sine reference, stationary",
        12, _SINE,
        {
            "lqr": _rows(_SINE, heave=(0.0499, -0.03276, _PI, 2.70e-6), roll=(0.2, -0.04278, _PI, 9.48e-5),
                         pitch=(0.099, -0.04612, _PI, 4.52e-5)),
            "mpc": _rows(_SINE, heave=(0.05, -0.0757, _PI, 2.05e-5), roll=(0.2, -0.05527, _PI, 1.76e-4),
                         pitch=(0.1, -0.07395, _PI, 7.78e-5)),
        },
    ),
    "table4": PaperTable(
        "table4", 4, "sine/zero",
        "Sine fit tracking 0 on the sine road (ω fixed at the road's 8.377 rad/s)",
        13, _T4,
        {
            "passive": _blank(_T4, ("heave", "pitch")),
            "lqr": _rows(_T4, heave=(None, None, None, None, 89.4), pitch=(None, None, None, None, 41.5)),
            "mpc": _rows(_T4, heave=(None, None, None, None, 93.2), pitch=(None, None, None, None, 92.5)),
        },
        note="Table 4's cells are not in the text; the reductions of amplitude are quoted from its prose.",
    ),
    "fig14": PaperTable(
        "fig14", None, "sine/step", "Step reference on the sine road (the paper gives only the figure)",
        14, _ROADSTEP, {"lqr": _blank(_ROADSTEP, _ALL3), "mpc": _blank(_ROADSTEP, _ALL3)},
        note="RMS error over the fit window. The 2% band of the heave step is 1 mm; a response whose "
        "residual road vibration exceeds its band never settles ('never').",
    ),
    "table5": PaperTable(
        "table5", 5, "sine/sine",
        "Sine fit tracking the sine reference on the sine road",
        15, _SINE,
        {
            "lqr": _rows(_SINE, heave=(0.04992, 0.00092, _PI, 8.2e-3), roll=(None, None, None, None),
                         pitch=(0.1001, -0.01919, _PI, 0.611)),
            "mpc": _rows(_SINE, heave=(0.04998, -0.07638, _PI, 5.3e-4), roll=(None, None, None, None),
                         pitch=(0.1, -0.0726, _PI, 9.2e-3)),
        },
        note="The paper lists no roll row (both tracks are the same road).",
    ),
    "table6": PaperTable(
        "table6", 6, "single-side/zero",
        "Fit of A sin(ωt + φ) + d tracking 0 on the single-side road (ω = 8.377 rad/s)",
        16, _T6,
        {
            "passive": _rows(_T6, heave=(0.0189, 0.002544, None, 8.377, 0.0403, 1.205e-4),
                             roll=(0.029, -0.0906, None, 8.377, 0.0672, 2.507e-4),
                             pitch=(0.0298, 0.05423, None, 8.377, 5.6e-4, 3.153e-4)),
            "lqr": _rows(_T6, heave=(0.00205, 0.02315, None, 8.377, 0.005, 1.455e-6),
                         roll=(0.0203, -0.1548, None, 8.377, 0.0488, 1.113e-4),
                         pitch=(0.0179, -0.0064, None, 8.377, 3.3e-4, 1.069e-4)),
            "mpc": _rows(_T6, heave=(0.00129, 1.409, None, 8.377, 1.75e-5, 3.046e-7),
                         roll=(0.0057, 1.245, None, 8.377, 9.1e-5, 8.201e-6),
                         pitch=(0.0056, 1.391, None, 8.377, 7.7e-5, 5.837e-6)),
        },
        note="φ − φ_passive is derived (the paper's own column for it is blank): unlike φ it does not "
        "depend on where t = 0 lies.",
    ),
    "table7": PaperTable(
        "table7", 7, "single-side/zero",
        "Reduction of vibration amplitude (and of the mean) against passive, single-side road",
        16, ("reduction", "offset_reduction"),
        {
            "lqr": _rows(("reduction", "offset_reduction"), heave=(89.2, 87.6), roll=(30.1, 27.4),
                         pitch=(39.8, None)),
            "mpc": _rows(("reduction", "offset_reduction"), heave=(93.2, None), roll=(80.3, None),
                         pitch=(81.2, None)),
        },
        note="Amplitude reductions and the LQR's mean reductions as the prose quotes them; "
        "the MPC means are 'close to 0'.",
    ),
    "fig17": PaperTable(
        "fig17", None, "single-side/step", "Step reference on the single-side road (figure only)",
        17, _ROADSTEP, {"lqr": _blank(_ROADSTEP, _ALL3), "mpc": _blank(_ROADSTEP, _ALL3)},
        note="RMS error over the fit window.",
    ),
    "table8": PaperTable(
        "table8", 8, "single-side/sine",
        "Sine fit tracking the sine reference on the single-side road",
        18, _SINE,
        {
            "lqr": _rows(_SINE, heave=(0.04997, -0.02789, _PI, 0.0256), roll=(0.1996, -0.05191, _PI, 0.2512),
                         pitch=(0.0998, -0.03787, _PI, 0.1529)),
            "mpc": _rows(_SINE, heave=(0.04999, -0.07636, _PI, 5.314e-4), roll=(0.2, -0.05528, _PI, 1.825e-4),
                         pitch=(0.1, -0.0726, _PI, 9.23e-3)),
        },
    ),
    "table9": PaperTable(
        "table9", 9, "iso-c/zero",
        "RMS tracking 0 on the ISO class C road (60 s)",
        19, _T9,
        {
            "passive": _rows(_T9, heave=(0.0268, None), pitch=(0.0122, None)),
            "lqr": _rows(_T9, heave=(0.0034, 87.3), pitch=(0.0083, 32.0)),
            "mpc": _rows(_T9, heave=(3.8e-4, 98.0), pitch=(0.0015, 87.7)),
        },
        note="The paper lists no roll row (identical tracks).",
    ),
    "fig20": PaperTable(
        "fig20", None, "iso-c/step", "Step reference on the ISO class C road (figure only)",
        20, _ROADSTEP, {"lqr": _blank(_ROADSTEP, _ALL3), "mpc": _blank(_ROADSTEP, _ALL3)},
        note="RMS error over the fit window.",
    ),
    "table10": PaperTable(
        "table10", 10, "iso-c/sine",
        "Sine fit tracking the sine reference on the ISO class C road",
        21, _SINE,
        {
            "lqr": _rows(_SINE, heave=(0.05019, 0.0412, _PI, 0.01136), roll=(None, None, None, None),
                         pitch=(0.0957, -0.06278, _PI, 0.0586)),
            "mpc": _rows(_SINE, heave=(0.05002, -0.07642, _PI, 1.1e-4), roll=(None, None, None, None),
                         pitch=(0.1001, -0.1116, _PI, 2.5e-3)),
        },
        note="The paper lists no roll row (identical tracks).",
    ),
}  # fmt: skip

# The paper's figure of each case.
FIGURES: dict[str, int] = {
    "flat/step": 11, "flat/sine": 12, "sine/zero": 13, "sine/step": 14, "sine/sine": 15,
    "single-side/zero": 16, "single-side/step": 17, "single-side/sine": 18,
    "iso-c/zero": 19, "iso-c/step": 20, "iso-c/sine": 21,
}  # fmt: skip


def paper_value(key: str, agent: str, signal: str, metric: str) -> Cell:
    """A published cell, with the derived φ − φ_passive of Table 6."""
    table = PAPER_TABLES[key]
    if metric == "dphase":
        if agent == "passive":
            return 0.0
        own = table.values.get(agent, {}).get(signal, {}).get("phase")
        ref = table.values.get("passive", {}).get(signal, {}).get("phase")
        return None if own is None or ref is None else own - ref
    return table.values.get(agent, {}).get(signal, {}).get(metric)


# --------------------------------------------------------------------------- §4.1.5, Table 11

#: Table 11 (Simscape, sine road 0.05 m / 1 m, reference 0): (peak, RMS) of roll [rad] and lateral
#: acceleration [m/s²] for each agent, as printed.
PAPER_TABLE11: dict[str, dict[str, tuple[float, float]]] = {
    "passive": {"roll": (0.0016, 7.3283e-4), "lateral_acc": (1.3573, 0.2608)},
    "lqr": {"roll": (7.0566e-4, 2.8505e-4), "lateral_acc": (1.2219, 0.1478)},
    "mpc": {"roll": (6.1541e-4, 1.3936e-4), "lateral_acc": (1.0336, 0.1516)},
}
TABLE11_CASES = {
    "sine/zero": "both tracks (the paper's road)",
    "single-side/zero": "left track only",
}


def paper_cell(key: str, agent: str, signal: str, metric: str) -> float:
    """A published cell the report's prose quotes; a ``KeyError`` if the table does not give it."""
    v = paper_value(key, agent, signal, metric)
    if v is None:
        raise KeyError(f"{key} gives no {metric} for {agent} {signal}")
    return float(v)


# --------------------------------------------------------------------------- §4.2, Tables 12–15

#: The real-car tests (§4.2), stationary car. Table 12 (steps of 0.05 and 0.1 rad on roll and
#: on pitch at t = 1 s: stable value, overshoot, stability time) keeps only its title in the text;
#: its prose: MPC has the smaller overshoot and the shorter stability time, LQR the better stable value.
#: Table 13 is the 0.1 rad, T = 2 s sine on roll and pitch together, which the actuators could not
#: follow; Table 14 the same at 0.05 rad. Cells: the fit (A [rad], φ [rad], ω [rad/s], SSE).
#: Table 14's rows carry no labels in the text; they are read in Table 13's order (LQR roll,
#: pitch, then MPC), which the prose's "LQR has the better amplitude" confirms.
PAPER_REALCAR_SINE: dict[str, dict[str, dict[str, tuple[float, float, float, float]]]] = {
    "table13": {
        "lqr": {"roll": (0.0768, -2.024, 3.142, 0.0082), "pitch": (0.0656, -1.984, 3.139, 0.0048)},
        "mpc": {"roll": (0.0761, -1.499, 3.129, 0.0445), "pitch": (0.0652, -1.567, 3.144, 0.0191)},
    },
    "table14": {
        "lqr": {"roll": (0.0516, -0.4034, _PI, 1.0e-3), "pitch": (0.0497, -0.3267, _PI, 4.3e-4)},
        "mpc": {"roll": (0.0428, -0.8649, _PI, 1.1e-3), "pitch": (0.0391, -0.8289, _PI, 7.7e-4)},
    },
}
#: Table 15 (the car driving on the single-side sine pavement, reference 0): RMS [rad] of roll
#: and pitch; the reductions the table prints are 1 − RMS/RMS_passive of these.
PAPER_TABLE15: dict[str, dict[str, float]] = {
    "passive": {"roll": 0.0486, "pitch": 0.0314},
    "lqr": {"roll": 0.0203, "pitch": 0.0189},
    "mpc": {"roll": 0.0196, "pitch": 0.0185},
}

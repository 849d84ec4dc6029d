"""The leaderboard page (``index.html``) embeds what the run computed: with a relative ``out``
(what ``make demo`` uses) every scenario's plot and the summary figure are there and decode as PNGs."""

from __future__ import annotations

import base64
import dataclasses
import io
from html.parser import HTMLParser

import matplotlib.image
import numpy as np
from taps_gym import leaderboard as lb
from taps_gym.scenarios import load_suite

PNG = b"\x89PNG\r\n\x1a\n"


class _Images(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.images: dict[str, str] = {}
        self.headings: list[str] = []
        self._tag = None

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.images[a.get("alt", "")] = a.get("src", "")
        self._tag = tag

    def handle_data(self, data):
        if self._tag in ("h1", "h2", "h3"):
            self.headings.append(data)


def test_page_embeds_every_plot_with_a_relative_out(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    suite = load_suite("smoke")
    suite = dataclasses.replace(suite, scenarios=suite.scenarios[:2])
    board = lb.run_leaderboard(suite, ["passive", "lqr"], 2, out=lb.Path("results"), plots=True)
    page = (tmp_path / "results" / "index.html").read_text()
    parser = _Images()
    parser.feed(page)
    assert set(parser.images) == {
        *(s.key for s in suite),
        "summary",
        "regret profile",
        "probability of improvement",
    }
    for alt, src in parser.images.items():
        head, _, data = src.partition(",")
        assert head == "data:image/png;base64", alt
        raw = base64.b64decode(data, validate=True)
        assert raw.startswith(PNG), alt
        img = matplotlib.image.imread(io.BytesIO(raw), format="png")
        assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100, alt
        assert np.ptp(img[..., :3]) > 0.1, f"{alt}: a blank image"  # something is drawn
    # The suite's figures come first, before the tables.
    assert page.index('alt="regret profile"') < page.index('alt="summary"') < page.index("<table>")
    assert board.figures and all(not p.is_absolute() for p in board.figures.values())


def test_render_html_takes_paths_relative_to_cwd_or_out(tmp_path, monkeypatch):
    out = tmp_path / "o"
    (out / "plots").mkdir(parents=True)
    png = PNG + b"rest"
    (out / "plots" / "a.png").write_bytes(png)
    monkeypatch.chdir(tmp_path)
    for path in (lb.Path("o/plots/a.png"), lb.Path("plots/a.png"), out / "plots" / "a.png"):
        page = lb.render_html("# t", {"a": path}, lb.Path("o"))
        assert base64.b64encode(png).decode() in page, path


def test_round_off_spreads_print_as_no_spread():
    assert lb.format_spread(2e-12, 1.3e4) == "0"
    # batched float32 inference gives seeds of a deterministic road ~1e-8 apart: not a spread
    assert lb.format_spread(8.6e-5, 1.4e4) == "0"
    assert lb.format_spread(0.0, 0.0) == "0"
    assert lb.format_spread(12.0, 1.3e4) == "12"
    assert lb.format_spread(0.031, 0.5) == "0.031"
    row = lb.Row(
        "lqr",
        "flat/step",
        [0, 1],
        1.3e4,
        2e-12,
        [1.3e4, 1.3e4],
        {"heave_rms": 0, "pitch_rms": 0, "roll_rms": 0},
    )
    board = lb.Leaderboard(suite=load_suite("smoke"), agents=["lqr"], seeds=[0, 1], out=None, rows=[row])
    md = board.markdown()
    assert "| 13000 (" in md and "± " not in md.split("J / J_passive)")[1] and "e-12" not in md
    row.J_std = 12.0
    assert "| 13000 ± 12 (" in board.markdown()

"""Tests of ``flexpath demo`` (flexpath.report): files, results, HTML, refusal to overwrite.

The quick demo runs once for the module (``--quick``: two training iterations
per controller, no repetitions) through the command line.
"""

from __future__ import annotations

import base64
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from flexpath.cli.main import main
from flexpath.conventions import CYCLE_S
from flexpath.controller.feedforward import FeedforwardController
from flexpath.studies.demo import DEMO_FILES, FIGURES, QUICK_ITERATIONS, demo_seeds, run_demo, write_outputs
from flexpath.report.figures import circle_geometry, circle_lag_s, radial_deviation, synchronous_deviation
from flexpath.report.html import data_uri, percent
from flexpath.report.table1 import CASES, PAPER_TABLE1, QUANTITIES, paper_reduction

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def demo_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("demo") / "flexpath-demo"
    assert main(["demo", "--out", str(out), "--quick", "--seed", "0"]) == 0
    return out


@pytest.fixture(scope="module")
def results(demo_dir) -> dict:
    return json.loads((demo_dir / "results.json").read_text(encoding="utf-8"))


def snapshot(d: Path) -> dict[str, tuple[bytes, int]]:
    return {p.name: (p.read_bytes(), p.stat().st_mtime_ns) for p in sorted(d.iterdir())}


# ------------------------------------------------------------------ the quick demo


def test_quick_demo_writes_every_promised_file(demo_dir):
    names = {p.name for p in demo_dir.iterdir()}
    assert names == set(DEMO_FILES)
    assert {"results.json", "report.html", "figure7.png", "figure8.png", "figure9.png",
            "error_along_path.png", "learning.png"} <= names
    for name in FIGURES:
        data = (demo_dir / name).read_bytes()
        assert data.startswith(PNG) and len(data) > 20_000, name
    # no staging directory left next to it
    assert [p.name for p in demo_dir.parent.iterdir()] == [demo_dir.name]
    for name in ("universal", "explicit", "explicit-circles"):
        ctrl = FeedforwardController.load(demo_dir / f"controller-{name}.json", expect_cycle_s=CYCLE_S)
        assert not ctrl.is_standard, name


def test_results_have_eight_finite_rows_and_the_paper(results):
    rows = results["rows"]
    assert [r["case"] for r in rows] == [c.case for c in CASES]
    for r in rows:
        assert {"case", "path", "robot", "controller"} <= set(r)
        for q in QUANTITIES:
            rms, mx = r[q]["rms_mm"], r[q]["max_mm"]
            assert math.isfinite(rms) and math.isfinite(mx) and 0 < rms <= mx, (r["case"], q)
        # the three differences add up as vectors: rms obeys the triangle inequality
        assert r["desired_arm"]["rms_mm"] <= r["desired_motor"]["rms_mm"] + r["motor_arm"]["rms_mm"] + 1e-9
    by = {r["case"]: r for r in rows}
    assert by["reference-explicit"]["path"] == "reference" and by["circles-standard"]["path"] == "circles"
    assert by["other-robot-standard"]["robot"] == "kr6:variant=3"
    assert by["reference-universal"]["controller"] == "universal"
    assert by["circles-learned-on-reference"]["controller"] == "explicit"
    paper = {r["case"]: r for r in results["paper"]}
    assert list(paper) == [c.case for c in CASES]
    for case, vals in PAPER_TABLE1.items():
        for q in QUANTITIES:
            assert paper[case][q] == {"rms_mm": vals[q][0], "max_mm": vals[q][1]}
    red = {r["case"]: r for r in results["reductions"]}
    assert red["reference-explicit"]["desired_arm"]["paper"] == pytest.approx(0.677, abs=1e-3)
    assert red["reference-explicit"]["headline"]


def test_settings_separate_training_and_evaluation_seeds(results):
    st = results["settings"]
    assert st["quick"] is True and st["max_iterations"] == QUICK_ITERATIONS and st["repeats"] == 0
    assert st["seeds"] == demo_seeds(0)
    train = {st["training"][k]["seed"] for k in ("universal", "explicit", "explicit-circles")}
    assert st["seeds"]["evaluation"] not in train and len(train) == 3
    assert st["training"]["universal"]["tracker_runs"] == 0
    assert st["training"]["explicit"]["tracker_runs"] >= 1
    assert st["flexpath_version"] and st["cycle_s"] == CYCLE_S


def test_learned_rows_beat_the_standard_rows_on_desired_arm(results):
    by = {r["case"]: r for r in results["rows"]}
    for c in CASES:
        if c.baseline:
            assert by[c.case]["desired_arm"]["rms_mm"] < by[c.baseline]["desired_arm"]["rms_mm"], c.case


def test_html_embeds_every_figure_and_references_nothing_outside(demo_dir, results):
    text = (demo_dir / "report.html").read_text(encoding="utf-8")
    srcs = re.findall(r'\bsrc\s*=\s*"([^"]*)"', text, flags=re.I)
    assert len(srcs) == len(FIGURES)
    embedded = set()
    for src in srcs:
        assert src.startswith("data:image/png;base64,"), src[:60]
        embedded.add(base64.b64decode(src.split(",", 1)[1]))
    assert embedded == {(demo_dir / name).read_bytes() for name in FIGURES}
    assert not re.search(r'\b(src|href)\s*=\s*"(?!data:|#)', text, flags=re.I)
    assert "http://" not in text and "https://" not in text
    assert "<script" not in text.lower() and "<link" not in text.lower()
    # the table shows the twin's numbers
    for r in results["rows"]:
        assert f"{r['desired_arm']['rms_mm']:.3f}" in text


def test_rerun_into_the_same_dir_is_refused_and_changes_nothing(demo_dir, capsys):
    before = snapshot(demo_dir)
    assert main(["demo", "--out", str(demo_dir), "--quick"]) == 2
    assert "not empty" in capsys.readouterr().err
    with pytest.raises(FileExistsError, match="force"):
        run_demo(demo_dir, quick=True)
    assert snapshot(demo_dir) == before


# ------------------------------------------------------------------ writing


def test_write_outputs_is_all_or_nothing_and_force_keeps_user_files(tmp_path):
    new = tmp_path / "a" / "out"
    write_outputs(new, {"results.json": b"1", "report.html": b"2"})
    assert {p.name: p.read_bytes() for p in new.iterdir()} == {"results.json": b"1", "report.html": b"2"}
    assert sorted(p.name for p in new.parent.iterdir()) == ["out"]
    empty = tmp_path / "empty"
    empty.mkdir()
    write_outputs(empty, {"results.json": b"3"})
    assert (empty / "results.json").read_bytes() == b"3"

    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_bytes(b"user")
    (mine / "results.json").write_bytes(b"old")
    before = snapshot(mine)
    with pytest.raises(FileExistsError, match="not empty"):
        write_outputs(mine, {"results.json": b"new"})
    assert snapshot(mine) == before
    write_outputs(mine, {"results.json": b"new", "report.html": b"page"}, force=True)
    assert {p.name: p.read_bytes() for p in mine.iterdir()} == {
        "notes.txt": b"user", "results.json": b"new", "report.html": b"page"}
    with pytest.raises(ValueError, match="plain name"):
        write_outputs(tmp_path / "x", {"../evil": b""})
    (tmp_path / "file").write_bytes(b"")
    with pytest.raises(NotADirectoryError):
        write_outputs(tmp_path / "file", {"a": b""})


# ------------------------------------------------------------------ geometry and text


def _line_circle(r: float = 0.04, v: float = 0.5) -> np.ndarray:
    """Line along +y into a CCW horizontal circle tangent to it, then on along +y."""
    c = np.array([1.06, 0.05, 0.75])
    n_line = 40
    y0 = c[1] - np.arange(n_line, 0, -1) * v * CYCLE_S
    line_in = np.stack([np.full(n_line, c[0] + r), y0, np.full(n_line, c[2])], axis=1)
    n_c = int(round(2 * np.pi * r / (v * CYCLE_S)))
    a = np.arange(n_c) * 2 * np.pi / n_c
    circ = c + r * np.stack([np.cos(a), np.sin(a), np.zeros(n_c)], axis=1)
    line_out = line_in[::-1].copy()
    line_out[:, 1] = c[1] + np.arange(1, n_line + 1) * v * CYCLE_S
    return np.concatenate([line_in, circ, line_out]), c, n_line, n_c


def test_circle_geometry_finds_and_fits_the_circle():
    x, c, n_line, n_c = _line_circle()
    g = circle_geometry(x, CYCLE_S)
    assert np.allclose(g.center, c, atol=1e-6) and g.radius == pytest.approx(0.04, abs=1e-6)
    assert np.allclose(g.normal, [0, 0, 1]) and g.axis_labels == ("x", "y")
    # the circle's samples, give or take the two at the junctions with the lines
    assert abs(g.start - n_line) <= 2 and abs(g.stop - (n_line + n_c)) <= 2
    sl = slice(g.start, g.stop)
    bigger = g.center + (x[sl] - g.center) * (1 + 0.001 / 0.04)  # 1 mm outward
    _, dev = radial_deviation(bigger, g)
    assert np.allclose(dev, 1.0, atol=1e-6)


def test_synchronous_deviation_and_lag_of_a_trailing_point():
    x, _, n_line, n_c = _line_circle()
    g = circle_geometry(x, CYCLE_S)
    lag = 3  # cycles
    trailing = np.concatenate([np.repeat(x[:1], lag, axis=0), x[:-lag]])
    sl = slice(n_line + lag, n_line + n_c)
    _, rad, out = synchronous_deviation(trailing[sl], x[sl], g)
    step = 2 * np.pi / n_c
    # a point trailing by the angle θ on the circle lies R (1 − cos θ) inside
    assert np.allclose(rad, -g.radius * (1 - np.cos(lag * step)) * 1e3, atol=1e-3)
    assert np.allclose(out, 0.0, atol=1e-9)
    assert circle_lag_s(trailing, x, g, CYCLE_S) == pytest.approx(lag * CYCLE_S, abs=1e-3)


def test_percent_and_paper_reductions():
    assert percent(0.677) == "−68 %" and percent(-0.1) == "+10 %" and percent(float("nan")) == "n/a"
    assert round(100 * paper_reduction("reference-explicit")) == 68
    assert round(100 * paper_reduction("circles-learned-on-reference")) == 69
    assert round(100 * paper_reduction("other-robot-learned-on-first-robot")) == 48
    with pytest.raises(ValueError, match="standard row"):
        paper_reduction("reference-standard")
    with pytest.raises(ValueError, match="PNG"):
        data_uri(b"GIF89a")

"""The scripts in examples/ run as the README says and reach the figures they print."""

from __future__ import annotations

import json
import os
import re
import runpy
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from flexpath.studies.compare import compare
from flexpath.studies.twin import train_twin

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def test_train_on_twin_example(tmp_path, capsys):
    mod = runpy.run_path(str(EXAMPLES / "train_on_twin.py"))
    mod["main"](str(tmp_path / "out"))
    out = capsys.readouterr().out
    assert (tmp_path / "out" / "ctrl.json").exists()
    rows = {tuple(ln.split()[:2]): float(ln.split()[-2]) for ln in out.splitlines() if ln.endswith("%")}
    assert set(rows) == {("kr6", "reference"), ("kr6", "circles"), ("kr6:variant=3", "reference")}
    assert all(v < -50 for v in rows.values())  # every case much better than the standard controller


@pytest.mark.skipif(shutil.which("bash") is None, reason="needs bash")
def test_file_loop_example(tmp_path):
    """The file loop (two encoder rounds) learns within 3 points of training the same cell directly."""
    env = {**os.environ, "FLEXPATH": f"{sys.executable} -m flexpath", "COLUMNS": "100"}
    res = subprocess.run(["bash", str(EXAMPLES / "file_loop.sh"), str(tmp_path / "cell"), "2"],
                         capture_output=True, text=True, env=env, timeout=600)
    assert res.returncode == 0, res.stderr[-2000:]
    cell = tmp_path / "cell"
    assert (cell / "ctrl3.json").exists() and (cell / "run2.h5").exists() and (cell / "tracker.toml").exists()
    # train --records --calibration: the static compensation of the calibration poses, carried to round 2
    doc = json.loads((cell / "ctrl3.json").read_text())
    assert doc["version"] == 6 and doc["static"]["quality"]["kept"], doc.get("static")
    ev = subprocess.run([sys.executable, "-m", "flexpath", "evaluate", "--controller", str(cell / "ctrl3.json"),
                         "--robot", "kr6", "--path", "reference", "--seed", "5", "--json", "-"],
                        capture_output=True, text=True, timeout=300)
    through_files = json.loads(ev.stdout)["reduction"]["desired_arm"]
    # the same cell (the twin, seed 11) trained directly, judged alike (seed 5)
    direct, path = train_twin("kr6", "reference", mode="external", seed=11)
    directly = compare(direct.controller, "kr6", path, seed=5).reduction["desired_arm"]
    print(f"reference: through files {-100 * through_files:.1f} %, directly {-100 * directly:.1f} %")
    assert through_files > directly - 0.03  # −93.9 against −94.9 % (2026-12-25)


def test_every_example_writes_into_a_folder_git_ignores():
    """An example run from the checkout leaves nothing git would pick up (its default work folder is ignored)."""
    ignored = {line.strip() for line in (EXAMPLES.parent / ".gitignore").read_text(encoding="utf-8").splitlines()}
    defaults = {}
    for script in sorted(EXAMPLES.glob("*.sh")):
        m = re.search(r'^WORK=\$\{1:-([^}]+)\}', script.read_text(encoding="utf-8"), flags=re.M)
        assert m, f"{script.name}: no WORK=${{1:-FOLDER}} default"
        defaults[script.name] = m.group(1)
    assert defaults, "no example scripts found"
    for name, folder in defaults.items():
        assert f"{folder}/" in ignored, f"{name} writes into {folder}/, which .gitignore does not cover"

"""Fleet studies (flexpath.studies.fleet): Dask against serial, resume, failures, summary.

The Dask tests start real worker processes (2, one thread each) on a short
path (1.4 s of robot time, ~0.13 s per evaluation), so they stay within a
few seconds each.
"""

from __future__ import annotations

import json
import logging
import os
import subprocess
import sys

import numpy as np
import pytest

pd = pytest.importorskip("pandas")
pytest.importorskip("pyarrow")

from flexpath.studies import fleet
from flexpath.studies.fleet import task as fleet_task  # noqa: E402
from flexpath.controller.feedforward import FeedforwardController
from flexpath.robot.params import load_robot  # noqa: E402

SHORT_TOML = """\
name = "short"
start = [1.05, -0.05, 0.75]
[limits]
standstill_before = 0.1
standstill_after = 0.2
[[move]]
type = "LIN"
to = [1.05, 0.05, 0.75]
[[move]]
type = "CIRCLE"
center = [1.01, 0.05, 0.75]
normal = [0.0, 0.0, 1.0]
"""

#: Metric columns compared between runs.
METRICS = fleet_task.metric_columns(False)

#: The task function itself (tests replace it by counting wrappers).
REAL_RUN_TASK = fleet_task.run_task


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("fleet-inputs")
    short = d / "short.toml"
    short.write_text(SHORT_TOML)
    # a lead of two cycles on every joint: a crude but real feedforward controller
    r = np.zeros((15, 6))
    r[1, :] = 1.0
    ctrl = FeedforwardController(cycle_s=0.012, n_d=15, r=r, trained_on={"mode": "external"})
    ctrl_file = d / "ctrl.json"
    ctrl.save(ctrl_file)
    return {"short": str(short), "controller": ctrl, "controller_file": str(ctrl_file), "dir": d}


@pytest.fixture(scope="module")
def serial_table(files):
    """3 robots × the short path, in this process: the reference numbers."""
    return fleet.run(files["controller"], robots=3, paths=[files["short"]], scheduler="serial")


@pytest.fixture(scope="module")
def cluster():
    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  scheduler_kwargs={"dashboard": False, "dashboard_address": "127.0.0.1:0"},
                                  silence_logs=logging.CRITICAL) as c:
        yield c.scheduler_address


# --------------------------------------------------------------------------- Dask
def test_cli_local_cluster_gives_the_serial_numbers(files, serial_table, tmp_path, capsys):
    pytest.importorskip("distributed")
    from flexpath.cli.main import main

    out = tmp_path / "study"
    rc = main(["fleet", "--controller", files["controller_file"], "--robots", "3", "--paths", files["short"],
               "--workers", "2", "--out", str(out)])
    assert rc == 0
    table = pd.read_parquet(out / "fleet.parquet")
    assert list(table["robot"]) == ["kr6:variant=0", "kr6:variant=1", "kr6:variant=2"]
    assert (table["status"] == "ok").all()
    # the same numbers to the last bit: each task is seeded and independent of where it runs
    np.testing.assert_array_equal(table[METRICS].to_numpy(float), serial_table[METRICS].to_numpy(float))
    # ... computed in worker processes, not here
    pids = {int(w.rsplit(":", 1)[1]) for w in table["worker"]}
    assert os.getpid() not in pids
    # the robots differ, and so do their results
    assert table["reduction_desired_arm"].nunique() == 3
    csv = pd.read_csv(out / "fleet.csv")
    np.testing.assert_allclose(csv["reduction_desired_arm"], table["reduction_desired_arm"], rtol=1e-12)
    summary = json.loads((out / "summary.json").read_text())
    red = table["reduction_desired_arm"].to_numpy()
    s = summary["paths"][files["short"]]
    assert s["median"] == pytest.approx(np.median(red))
    assert s["share_ge_50"] == pytest.approx(np.mean(red >= 0.5))
    assert s["worst"]["variant_seed"] == int(table["variant_seed"][np.argmin(red)])
    # each unit's geometry floor bounds what the type's controller can show on it
    assert (table["geometry_floor_rms_mm"] > 0).all()
    assert (red < table["reduction_desired_arm_bound"]).all()
    assert s["geometry_bound"]["median"] == pytest.approx(np.median(table["reduction_desired_arm_bound"]))
    for png in ("reduction_hist.png", "reduction_vs_deviation.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    err = capsys.readouterr().err
    assert "≥ 50 %" in err and "geometry bounds" in " ".join(err.split())


def test_failing_task_is_reported_and_the_others_complete_then_rerun_runs_only_it(files, cluster, tmp_path):
    from flexpath.paths import load_path
    from flexpath.paths.io import write_path_csv
    from flexpath.robot.model import RobotModel

    bad = tmp_path / "bad.csv"
    bad.write_text("t,x,y,z\n0.0,1.0,0.0\n")  # a row short of a column
    out = tmp_path / "study"
    events = []
    df = fleet.run(files["controller"], robots=2, paths=[files["short"], str(bad)], scheduler=cluster, out=out,
                   figures=False, on_event=lambda kind, info: events.append(kind))
    ok, failed = df[df["status"] == "ok"], df[df["status"] == "failed"]
    assert list(ok["path"]) == [files["short"]] * 2
    assert list(failed["path"]) == [str(bad)] * 2 and list(failed["robot"]) == ["kr6:variant=0", "kr6:variant=1"]
    assert (failed["attempts"] == 2).all()  # retried once on the cluster
    assert all("bad.csv" in e and "row 2" in e for e in failed["error"])  # names the user's file, not a copy
    assert failed["reduction_desired_arm"].isna().all()
    assert events.count("retry") == 2 and events.count("failed") == 2
    reported = json.loads((out / "failures.json").read_text())
    assert {(f["robot"], f["path"]) for f in reported} == {("kr6:variant=0", str(bad)), ("kr6:variant=1", str(bad))}
    assert len(df.attrs["summary"]["failures"]) == 2
    # the good tasks equal the serial numbers, and only they have result files
    np.testing.assert_array_equal(ok[METRICS].to_numpy(float),
                                  fleet.run(files["controller"], robots=2, paths=[files["short"]],
                                            scheduler="serial")[METRICS].to_numpy(float))
    task_files = sorted((out / "tasks").iterdir())
    assert len(task_files) == 2
    stamps = {f.name: (f.stat().st_mtime_ns, f.read_text()) for f in task_files}

    # fix the file: a rerun runs the two failed tasks only
    write_path_csv(load_path(files["short"], RobotModel.from_params(load_robot("kr6"))), bad, overwrite=True)
    df2 = fleet.run(files["controller"], robots=2, paths=[files["short"], str(bad)], scheduler=cluster, out=out,
                    figures=False)
    assert (df2["status"] == "ok").all()
    assert df2.attrs["study"]["n_resumed"] == 2 and df2.attrs["study"]["n_run"] == 2
    assert {f.name: (f.stat().st_mtime_ns, f.read_text()) for f in (out / "tasks").iterdir()
            if f.name in stamps} == stamps
    assert list(df2["resumed"]) == [True, False, True, False]
    # the CSV copy of the short path gives the short path's numbers
    np.testing.assert_allclose(df2.loc[1, METRICS].to_numpy(float), df2.loc[0, METRICS].to_numpy(float),
                               rtol=1e-6)


# --------------------------------------------------------------------------- resume (serial)
def _counting(monkeypatch, *, stop_after: int | None = None, fail_first: str | None = None):
    """Replace the task function by one that counts calls (and may fail once or interrupt)."""
    real = REAL_RUN_TASK
    calls: list[str] = []

    def run_task(task, *args):
        calls.append(task.key)
        if fail_first is not None and task.key == fail_first and calls.count(task.key) == 1:
            raise RuntimeError("transient failure")
        if stop_after is not None and len(calls) > stop_after:
            raise KeyboardInterrupt
        return real(task, *args)

    monkeypatch.setattr(fleet_task, "run_task", run_task)
    return calls


def test_interrupted_study_resumes_without_recomputing(files, serial_table, tmp_path, monkeypatch):
    out = tmp_path / "study"
    calls = _counting(monkeypatch, stop_after=2)
    with pytest.raises(KeyboardInterrupt):
        fleet.run(files["controller"], robots=3, paths=[files["short"]], scheduler="serial", out=out, figures=False)
    assert len(list((out / "tasks").glob("*.json"))) == 2
    assert not list((out / "tasks").glob(".*"))  # no half-written file left

    calls = _counting(monkeypatch)
    progress = []
    df = fleet.run(files["controller"], robots=3, paths=[files["short"]], scheduler="serial", out=out,
                   figures=False, progress=lambda done, total: progress.append((done, total)))
    assert calls == ["robot00002-" + fleet.study._slug(files["short"])]  # only the unfinished task ran
    assert progress == [(2, 3), (3, 3)]
    np.testing.assert_array_equal(df[METRICS].to_numpy(float), serial_table[METRICS].to_numpy(float))
    # more robots later: only the new ones run
    calls.clear()
    df = fleet.run(files["controller"], robots=2, variant_seed_start=2, paths=[files["short"]],
                   scheduler="serial", out=out, figures=False)
    assert len(calls) == 1 and list(df["variant_seed"]) == [2, 3]


def test_restart_with_other_settings_is_refused_unless_forced(files, tmp_path, monkeypatch):
    out = tmp_path / "study"
    kw = dict(robots=1, paths=[files["short"]], scheduler="serial", out=out, figures=False)
    fleet.run(files["controller"], **kw)
    with pytest.raises(fleet.StudySettingsError, match=r"seed = 0, now 1.*--force"):
        fleet.run(files["controller"], seed=1, **kw)
    other = FeedforwardController(cycle_s=0.012, n_d=15, r=np.zeros((15, 6)))
    with pytest.raises(fleet.StudySettingsError, match="controller_sha256"):
        fleet.run(other, **kw)
    with open(files["short"], "a") as f:  # a path file changed under finished tasks
        f.write("# edited\n")
    try:
        with pytest.raises(fleet.StudySettingsError, match="changed since its finished tasks"):
            fleet.run(files["controller"], **kw)
    finally:
        (files["dir"] / "short.toml").write_text(SHORT_TOML)
    calls = _counting(monkeypatch)
    df = fleet.run(files["controller"], seed=1, force=True, **kw)
    assert len(calls) == 1 and df.attrs["study"]["n_resumed"] == 0
    assert json.loads((out / "study.json").read_text())["settings"]["seed"] == 1


def test_a_task_is_retried_once(files, monkeypatch):
    key = fleet.make_tasks(robots=1, paths=[files["short"]])[0].key
    calls = _counting(monkeypatch, fail_first=key)
    events = []
    df = fleet.run(files["controller"], robots=1, paths=[files["short"]], scheduler="serial",
                   on_event=lambda kind, info: events.append((kind, info.get("error"))))
    assert calls == [key, key]
    assert df["status"].tolist() == ["ok"] and df["attempts"].tolist() == [2]
    assert events[0] == ("retry", "RuntimeError: transient failure")


def test_train_per_robot_evaluates_the_robots_own_controller(files, monkeypatch):
    from flexpath.studies.fleet import task as train_mod  # where the task calls train_twin

    seen = []

    class Result:  # what train_twin returns, without minutes of training: the fleet controller itself
        controller, converged, tracker_runs, encoder_runs = files["controller"], True, 2, 5

    def fake_train_twin(robot, path, *, seed, settings):
        seen.append((robot, path.name, seed, settings.mode, settings.max_iterations))
        return Result(), path

    monkeypatch.setattr(train_mod, "train_twin", fake_train_twin)
    df = fleet.run(files["controller"], robots=2, paths=[files["short"]], scheduler="serial", train_per_robot=True,
                   train_max_iterations=3)
    tasks = fleet.make_tasks(robots=2, paths=[files["short"]])
    assert seen == [(t.robot, "short", t.run_seed, "external", 3) for t in tasks]
    # the same controller on the same seeded twin: the "trained" columns repeat the fleet controller's
    np.testing.assert_array_equal(df["trained_reduction_desired_arm"], df["reduction_desired_arm"])
    np.testing.assert_array_equal(df["trained_desired_arm_rms_mm"], df["controller_desired_arm_rms_mm"])
    assert df["trained_converged"].all() and (df["trained_tracker_runs"] == 2).all()
    assert "trained" in df.attrs["summary"]


def test_train_per_robot_study_keeps_every_training_setting(files, tmp_path, monkeypatch):
    import json

    from flexpath.studies.fleet import task as train_mod  # where the task calls train_twin

    class Result:
        controller, converged, tracker_runs, encoder_runs = files["controller"], True, 2, 5

    monkeypatch.setattr(train_mod, "train_twin", lambda robot, path, *, seed, settings: (Result(), path))
    out = tmp_path / "study"
    kw = dict(robots=1, paths=[files["short"]], scheduler="serial", out=out, figures=False, train_per_robot=True)
    fleet.run(files["controller"], **kw)
    doc = json.loads((out / "study.json").read_text())
    stored = doc["settings"]["train_settings"]
    assert stored["model_prior"] == train_mod.TrainSettings().model_prior and stored["static"] is True
    fleet.run(files["controller"], **kw)  # the same defaults: resumes
    # a study whose units were trained with other defaults (an earlier flexpath) is not mixed in
    doc["settings"]["train_settings"]["model_prior"] = 0.0
    (out / "study.json").write_text(json.dumps(doc))
    with pytest.raises(fleet.StudySettingsError, match=r"train_settings\.model_prior = 0\.0, now 0\.0003"):
        fleet.run(files["controller"], **kw)
    del doc["settings"]["train_settings"]
    (out / "study.json").write_text(json.dumps(doc))
    with pytest.raises(fleet.StudySettingsError, match="train_settings not stored"):
        fleet.run(files["controller"], **kw)


# --------------------------------------------------------------------------- pieces
def test_robot_deviations_follow_the_drawn_scatter():
    nominal = load_robot("kr6")
    v = load_robot("kr6:variant=5")
    dev = fleet.robot_deviations(v)
    k, k0 = np.array(v.data["joints"]["gear_stiffness"]), np.array(nominal.data["joints"]["gear_stiffness"])
    np.testing.assert_allclose([dev[f"stiffness_rel_A{j}"] for j in range(1, 7)], k / k0 - 1, rtol=1e-12)
    assert max(abs(dev[f"damping_rel_A{j}"]) for j in range(1, 7)) <= 0.30
    links = {c: x for c, x in dev.items() if c.startswith("link_")}
    assert sorted(links) == ["link_a1_mm", "link_a2_mm", "link_a3_mm", "link_d1_mm", "link_d4_mm", "link_d6_mm"]
    assert 0 < max(abs(x) for x in links.values()) <= 0.5
    assert dev["dev_link_mm"] == pytest.approx(np.sqrt(np.mean(np.square(list(links.values())))))
    assert dev["encoder_offset_A3_deg"] == pytest.approx(v.data["encoder_offset_deg"][2])
    assert all(x == 0 for x in fleet.robot_deviations(nominal).values())


def test_summary_on_known_reductions():
    seeds = np.arange(20)
    dev = np.linspace(0.01, 0.14, 20)
    rng = np.random.default_rng(3)
    rng.shuffle(dev)
    red = 0.8 - 2.0 * dev  # a softer/stiffer gear costs reduction: ρ = −1
    rows = [{"robot": f"kr6:variant={s}", "variant_seed": int(s), "path": "reference", "status": "ok", "error": None,
             "attempts": 1, "reduction_desired_arm": r, "dev_stiffness": d, "stiffness_rel_A2": d,
             "dev_damping": 0.1, "standard_desired_arm_rms_mm": 0.8, "controller_desired_arm_rms_mm": 0.8 * (1 - r)}
            for s, r, d in zip(seeds, red, dev)]
    rows.append({"robot": "kr6:variant=20", "variant_seed": 20, "path": "reference", "status": "failed",
                 "error": "PathError: x", "attempts": 2, "reduction_desired_arm": np.nan, "dev_stiffness": 0.0,
                 "stiffness_rel_A2": 0.0, "dev_damping": 0.1})
    s = fleet.summarize(pd.DataFrame(rows))
    p = s["paths"]["reference"]
    assert p["n"] == 20 and s["n_failed"] == 1
    assert p["median"] == pytest.approx(np.median(red)) and p["p05"] == pytest.approx(np.percentile(red, 5))
    assert p["share_ge_50"] == pytest.approx(np.mean(red >= 0.5))
    assert p["worst"]["variant_seed"] == int(seeds[np.argmax(dev)])
    assert p["rank_correlation"]["groups"]["stiffness"] == pytest.approx(-1.0)
    assert p["rank_correlation"]["groups"]["damping"] is None  # constant deviation: undefined
    assert p["rank_correlation"]["strongest_parameters"][0] == {"parameter": "stiffness_rel_A2", "rho": -1.0}
    assert p["rank_correlation"]["group_strongest"]["stiffness"] == {"parameter": "stiffness_rel_A2", "rho": -1.0}
    assert s["failures"] == [{"robot": "kr6:variant=20", "variant_seed": 20, "path": "reference",
                              "error": "PathError: x", "attempts": 2}]
    assert s["all_paths"]["n_robots"] == 20  # the robot whose task failed is not judged


def test_fleet_imports_without_dask_and_asks_for_the_extra(files, monkeypatch, capsys):
    code = "import sys, flexpath.studies.fleet, flexpath.cli.fleet; print(sorted(m for m in ('dask', 'distributed', " \
           "'pandas', 'pyarrow') if m in sys.modules))"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert res.stdout.strip() == "[]"
    monkeypatch.setitem(sys.modules, "distributed", None)  # as if not installed
    with pytest.raises(fleet.MissingExtraError, match=r"pip install 'flexpath\[fleet\]'"):
        fleet.run(files["controller"], robots=1, paths=[files["short"]])
    from flexpath.cli.main import main

    assert main(["fleet", "--controller", files["controller_file"], "--robots", "1", "--out", "unused"]) == 2
    assert "flexpath[fleet]" in capsys.readouterr().err


def test_unit_calibration_runs_each_unit_with_its_own_static_compensation(files, serial_table):
    """Each unit's twin measures its calibration poses first; the standard runs are the same as without."""
    df = fleet.run(files["controller"], robots=3, paths=[files["short"]], scheduler="serial", unit_calibration=True)
    assert len(df) == 3
    np.testing.assert_allclose(df["standard_desired_arm_rms_mm"], serial_table["standard_desired_arm_rms_mm"])
    # the crude controller has no static compensation of its own: the units' own one is added
    assert (df["controller_desired_arm_rms_mm"] < serial_table["controller_desired_arm_rms_mm"]).all()

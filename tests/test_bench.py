"""``wmrf bench``: metric formulas, suite freezing, bad input, resume, atomic writes, backends."""

from __future__ import annotations

import dataclasses
import io
import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest import kill_when

from baselines.classical import ClassicalConfig, ClassicalPolicy, kanayama
from wmrf_env.bench import controllers as bc
from wmrf_env.bench import metrics as bm
from wmrf_env.bench import suites as bs
from wmrf_env.bench.bench import plan, run_bench
from wmrf_env.bench.report import strip_timing
from wmrf_env.bench.runner import Measurement

# The frozen hashes, written down when each version was frozen. A failure here means a
# suite definition (or a package default it resolves) changed: add a new version instead.
FROZEN = {
    "standard-v1": "097ece94eb5322128132099a3445f803129c602026d8083e258b59b25752faf4",
    "standard-v2": "21e105594c9194cb326488a2fc9b7674dd22cda2e1a2122e44cbf605933839e1",
    "smoke-v1": "350b12eaac985e36437190b85f751927057dc71180f5b2bd3d9ec479b684b096",
}

TINY = dict(suite="smoke", controllers=["classical", "reference"], seeds=[5, 6], seconds=1.0)


# -- metric formulas on hand-computed episodes -----------------------------------------------
def _episode(**over):
    """Four steps of 0.1 s, one follower; skip 0.2 s keeps steps 2..4 (t = 0.2, 0.3, 0.4)."""
    base = dict(
        t=np.array([0.1, 0.2, 0.3, 0.4]),
        skip=0.2,
        leader_error=np.array([[3.0, 4.0, 0], [0.0, 0.03, 0], [0.03, 0.04, 0], [0.0, 0.0, 0]]),
        u=np.array([[0.0, 0.0], [1.0, 2.0], [3.0, 0.0], [10.0, -10.0]]),
        u_max=np.array([10.0, 64.0]),
        F=np.array([[0.0, 0.0], [1.0, 1.0], [1.0, 1.0], [1.0, 1.0]]),
        F_hat=np.array([[0.0, 0.0], [1.0, 1.0], [2.0, 1.0], [1.0, 3.0]]),
        positions=np.array(
            [[[0, 0], [0, 1]], [[0, 0], [0, 2]], [[0, 0], [0, 0.5]], [[0, 0], [0, 3]]], float
        ),
        desired_positions=np.array([[[0, 1]], [[0, 1]], [[0, 1]], [[0, 1]]], float),
        velocities=np.array(
            [[[1, 0], [1, 0]], [[5, 0], [1, 0]], [[1, 0], [1, 0]], [[1, 0], [1, 0]]], float
        ),
        formation=np.array([[[1, np.pi / 2, 0]]] * 4, float),
        slots=np.array([[1.0, np.pi / 2, 0.0]]),
        bounds={
            "v": (0.0, 4.0),
            "w": (-1.5, 1.5),
            "rho": (0.5, 3.5),
            "psi_dev": 1.0,
            "beta": (-1.0, 1.0),
        },
        failed=False,
        fail_floor=5.0,
        qp_times=np.array([1e-6, 2e-6, 3e-6, 4e-6, 100e-6]),
        fallbacks=2,
    )
    base.update(over)
    return base


def test_episode_metrics_by_hand():
    m = bm.episode_metrics(**_episode())
    # leader |e| over S = [0.03, 0.05, 0.0]
    assert m["leader_rmse"] == pytest.approx(np.sqrt((0.03**2 + 0.05**2 + 0) / 3))
    assert m["leader_max"] == pytest.approx(0.05)
    # |e| = [5, .03, .05, 0] <= 0.05 from t = 0.2 on
    assert m["settling_time"] == pytest.approx(0.2)
    # follower distance to its slot over S: [1, 0.5, 2]
    assert m["formation_rmse_per"] == [pytest.approx(np.sqrt((1 + 0.25 + 4) / 3))]
    assert m["formation_max"] == pytest.approx(2.0)
    assert m["effort"] == pytest.approx((5 + 9 + 200) / 3)
    # increments inside S: |(3,0)-(1,2)|_1 = 4, |(10,-10)-(3,0)|_1 = 17
    assert m["chattering"] == pytest.approx((4 + 17) / 2)
    # F_hat - F over S: (0,0), (1,0), (0,2)
    assert m["estimate_rmse"] == pytest.approx(np.sqrt((0 + 1 + 4) / 3))
    # v = 5 > 4 at step 2 only (formation stays inside its box): 1 of 4 steps
    assert m["constraint_violation"] == pytest.approx(0.25)
    # |u1| = 10 = u_max at step 4: 1 of 4
    assert m["saturation"] == pytest.approx(0.25)
    assert m["min_distance"] == pytest.approx(0.5)
    assert m["qp_time_p50"] == pytest.approx(3.0)
    assert m["qp_time_max"] == pytest.approx(100.0)
    assert m["qp_time_p95"] == pytest.approx(np.percentile([1, 2, 3, 4, 100], 95))
    assert m["fallbacks"] == 2 and m["failed"] is False


def test_episode_metrics_formation_box_and_no_estimate():
    X = np.array(
        [
            [[1, np.pi / 2, 0]],
            [[4.0, np.pi / 2, 0]],
            [[1, np.pi / 2 + 1.5, 0]],
            [[1, np.pi / 2, -1.2]],
        ]
    )
    m = bm.episode_metrics(
        **_episode(formation=X, F_hat=None, qp_times=None, velocities=np.ones((4, 2, 2)))
    )
    assert m["constraint_violation"] == pytest.approx(0.75)  # rho, psi and beta, once each
    assert np.isnan(m["estimate_rmse"]) and np.isnan(m["qp_time_p95"])


def test_failed_episode_is_floored():
    m = bm.episode_metrics(**_episode(failed=True), seconds=40.0)
    assert m["leader_rmse"] == 5.0 and m["leader_max"] == 5.0
    assert m["formation_rmse"] == 5.0 and m["settling_time"] == 40.0
    big = bm.floor_failure({"leader_rmse": 7.0, "leader_max": 9.0}, 5.0, 10.0)
    assert big["leader_rmse"] == 7.0 and big["leader_max"] == 9.0  # never lowered


def test_settling_time_cases():
    t = np.array([1.0, 2.0, 3.0, 4.0])
    assert bm._settling(t, np.array([0.0, 0.0, 0.0, 0.0])) == 1.0
    assert bm._settling(t, np.array([1.0, 0.0, 1.0, 0.0])) == 4.0
    assert bm._settling(t, np.array([0.0, 0.0, 0.0, 1.0])) == 4.0  # out at the end: the end
    assert bm.settling_time(t, np.array([0.0, 0.0, 0.0, 1.0]), 0.05) is None  # the shared one


def test_iqm_and_stratified_bootstrap():
    assert bm.iqm(np.array([1.0, 2.0, 3.0, 4.0])) == pytest.approx(2.5)
    assert bm.iqm(np.array([100.0, 1, 2, 3, 4, 5, 6, -50])) == pytest.approx(3.5)
    # stratified: each replicate keeps three of each group, so the pooled mean is always 5
    lo, hi = bm.stratified_bootstrap_ci([np.zeros(3), np.full(3, 10.0)], lambda a: a.mean(1))
    assert lo == hi == pytest.approx(5.0)
    agg = bm.aggregate([np.array([1.0, np.nan, 3.0])])
    assert agg["n"] == 2 and agg["mean"] == 2.0
    assert agg["mean_ci95"][0] >= 1.0 and agg["mean_ci95"][1] <= 3.0
    assert bm.aggregate([np.array([np.nan])])["n"] == 0


def test_bootstrap_ci_oracles():
    rng = np.random.default_rng(3)
    x = rng.normal(2.0, 1.0, 2000)
    lo, hi = bm.bootstrap_ci(x)
    assert lo < 2.0 < hi and hi - lo < 0.2  # half-width ~ 1.96 / sqrt(2000) = 0.044
    # the percentile interval of the mean is about mean +- 1.96 standard errors
    se = x.std(ddof=1) / np.sqrt(x.size)
    assert lo == pytest.approx(x.mean() - 1.96 * se, abs=0.3 * se)
    assert hi == pytest.approx(x.mean() + 1.96 * se, abs=0.3 * se)
    assert bm.bootstrap_ci(x, seed=5) == bm.bootstrap_ci(x, seed=5)  # seeded
    lo_i, hi_i = bm.bootstrap_ci(x, stat=lambda a: bm.iqm(a, 1))
    assert lo_i < bm.iqm(x) < hi_i


def test_bootstrap_ci_degenerate_inputs_do_not_warn():
    # pytest turns RuntimeWarnings (scipy's DegenerateDataWarning included) into errors
    assert bm.bootstrap_ci(np.array([3.0])) == (3.0, 3.0)
    assert bm.bootstrap_ci(np.full(7, 1.5)) == (1.5, 1.5)
    assert all(np.isnan(bm.bootstrap_ci(np.zeros(0))))
    lo, hi = bm.bootstrap_ci(np.array([1.0, 2.0]))
    assert 1.0 <= lo <= hi <= 2.0
    # one-observation and constant strata join the pool as constants
    lo, hi = bm.stratified_bootstrap_ci(
        [np.array([4.0]), np.array([0.0, 2.0]), np.array([])], lambda a: a.mean(1)
    )
    assert 4 / 3 <= lo < hi <= 8 / 3  # (4 + a + b) / 3, a and b drawn from {0, 2}
    agg = bm.aggregate([np.array([2.0]), np.array([2.0, 2.0])])
    assert agg["mean_ci95"] == [2.0, 2.0] and agg["iqm_ci95"] == [2.0, 2.0]


def test_stratified_ci_is_narrower_for_stratum_shifted_data():
    rng = np.random.default_rng(0)
    groups = [rng.normal(10.0 * k, 1.0, 10) for k in range(3)]
    mean = lambda a: a.mean(1)
    lo_s, hi_s = bm.stratified_bootstrap_ci(groups, mean)
    lo_u, hi_u = bm.bootstrap_ci(np.concatenate(groups), n_boot=2000, stat=mean)
    pooled = np.concatenate(groups).mean()
    assert lo_s < pooled < hi_s and lo_u < pooled < hi_u
    assert hi_s - lo_s < 0.25 * (hi_u - lo_u)  # the between-scenario spread is not resampled


def test_progress_plain_lines_off_a_terminal_and_tqdm_on_one():
    from wmrf_env.bench.bench import Progress

    res = dict(controller="c", scenario="s", wall_s=1.0, status="ok", episodes=[{"failed": 0}])
    log = io.StringIO()
    p = Progress(3, 1, log)
    p.update(res)
    p.update(dict(res, episodes=[{"failed": 1}]))
    p.close()
    lines = log.getvalue().splitlines()
    assert len(lines) == 2 and lines[0].startswith("[") and "2/3" in lines[0]
    assert "ETA" in lines[0] and lines[1].endswith("c x s: 1.0 s, 1 failed")

    class Tty(io.StringIO):
        def isatty(self):
            return True

    tty = Tty()
    p = Progress(3, 1, tty)
    p.update(res)
    p.update(res)
    p.close()
    out = tty.getvalue()
    assert "\r" in out and "3/3" in out and "c x s: 1.0 s, ok" in out


# -- suites -------------------------------------------------------------------------------------
def test_suite_hashes_are_frozen():
    assert {k: bs.suite_hash(s) for k, s in bs.SUITES.items()} == FROZEN
    assert bs.FROZEN == FROZEN
    for name in ("standard", "standard-v1", "standard-v2", "smoke"):
        bs.get_suite(name)
    assert bs.get_suite("standard").id == "standard-v2"  # the newest version by default


def test_standard_v2_keeps_v1_and_adds_the_link_conditions():
    v1, v2 = bs.get_suite("standard-v1"), bs.get_suite("standard-v2")
    old = {sc.name: sc for sc in v1.scenarios}
    for sc in v2.scenarios:
        if sc.name in old and sc.name != "comm_delay":
            assert sc == old[sc.name]  # the same scenario, seeds included
    links = {
        sc.name: (sc.comm_delay, sc.comm_jitter, sc.comm_dropout, len(sc.seeds))
        for sc in v2.scenarios
        if sc.name.startswith("comm")
    }
    assert links == {
        "comm_delay": (0.2, 0.0, 0.0, 30),
        "comm_delay_100ms": (0.1, 0.0, 0.0, 30),
        "comm_delay_300ms": (0.3, 0.0, 0.0, 30),
        "comm_delay_400ms": (0.4, 0.0, 0.0, 30),
        "comm_jitter": (0.1, 0.2, 0.0, 30),
        "comm_dropout": (0.2, 0.0, 0.8, 30),
    }
    assert v2.scenario("comm_delay").seeds[:10] == old["comm_delay"].seeds


def test_edited_suite_is_refused(monkeypatch):
    s = bs.SUITES["smoke-v1"]
    edited = dataclasses.replace(
        s, scenarios=(dataclasses.replace(s.scenarios[0], seconds=5.0),) + s.scenarios[1:]
    )
    monkeypatch.setitem(bs.SUITES, "smoke-v1", edited)
    with pytest.raises(RuntimeError, match="no longer matches its frozen definition"):
        bs.get_suite("smoke")


def test_standard_suite_covers_the_shifts():
    s = bs.get_suite("standard")
    names = {sc.name for sc in s.scenarios}
    assert {
        "paper",
        "train",
        "bumps_strong",
        "coulomb_viscous",
        "mismatch",
        "sensor_noise",
        "figure_eight",
        "random_smooth",
        "four_followers",
        "comm_delay",
    } <= names
    for sc in s.scenarios:
        cfg = sc.env_config()
        assert cfg.leader_action == "torque" and cfg.resolved_step_dt == 0.01
        assert len(sc.seeds) >= 10 or sc.deterministic
    assert s.scenario("four_followers").env_config().n_followers == 4
    assert s.scenario("mismatch").env_config().param_randomization == 0.3


# -- bad input ---------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(suite_name="nope"), "unknown suite 'nope'; valid choices: smoke, smoke-v1"),
        (
            dict(scenarios=["nope"]),
            "unknown scenario 'nope' in suite standard-v2; valid choices: paper, train",
        ),
        (dict(controllers=["nope"]), "unknown controller 'nope': not a built-in \\(reference"),
        (dict(controllers=["classical", "classical"]), "distinct"),
        (dict(seeds=[]), "must not be empty"),
        (dict(seeds=[1, -2]), "in \\[0, 2\\*\\*63\\), got -2"),
        (dict(seeds=[1, 1]), "distinct, repeated: \\[1\\]"),
        (dict(seeds=[1.5]), "integers, got 1.5"),
        (dict(seeds="12"), "list of integers"),
        (dict(seconds=-1.0), "--seconds must be in"),
    ],
)
def test_bad_input_fails_at_once(kwargs, match):
    with pytest.raises(ValueError, match=match):
        plan(**kwargs)


def test_unreadable_model_files(tmp_path):
    run = tmp_path / "run"
    (run / "final").mkdir(parents=True)
    with pytest.raises(ValueError, match="unreadable model, missing .*config.json"):
        bc.resolve_controller(str(run))
    (run / "config.json").write_text("{not json")
    (run / "final" / "model.zip").write_bytes(b"garbage")
    with pytest.raises(ValueError, match="unreadable .*config.json"):
        bc.resolve_controller(str(run))
    (run / "config.json").write_text(json.dumps({"algo": "ppo"}))
    with pytest.raises(ValueError, match="not a zip archive"):
        bc.resolve_controller(f"mine={run}")


def test_backend_and_workers_are_checked(tmp_path):
    with pytest.raises(ValueError, match="backend must be one of \\('local', 'ray'\\)"):
        run_bench(**TINY, out=tmp_path, backend="dask")
    with pytest.raises(ValueError, match="workers must be >= 1, got 0"):
        run_bench(**TINY, out=tmp_path, workers=0)


def test_cli_reports_bad_input(capsys):
    from wmrf_env.cli import main

    assert main(["bench", "--suite", "nope"]) == 2
    assert "valid choices" in capsys.readouterr().err
    assert main(["bench", "--seeds", "3:3"]) == 2
    assert "must not be empty" in capsys.readouterr().err
    assert main(["bench", "--list"]) == 0
    assert "standard-v2" in capsys.readouterr().out


# -- running, resuming, failures -----------------------------------------------------------
def _files(out: Path) -> dict[str, str]:
    return {p.name: p.read_text() for p in (out / "cells").glob("*.json")}


def _without_generated(md: str) -> str:
    return "\n".join(line for line in md.splitlines() if not line.startswith("_Generated"))


def test_bench_writes_outputs_and_reruns_identically(tmp_path):
    out = tmp_path / "b"
    log = io.StringIO()
    r1 = run_bench(**TINY, out=out, workers=1, stream=log)
    assert {"results.json", "episodes.csv", "summary.csv", "summary.md", "summary.png"} <= {
        p.name for p in out.iterdir()
    }
    assert len(r1["cells"]) == 6 and all(c["status"] == "ok" for c in r1["cells"])
    assert "6 to run" in log.getvalue()
    before = {n: (out / n).read_text() for n in ("episodes.csv", "summary.csv", "summary.md")}
    cells_before = _files(out)
    log2 = io.StringIO()
    r2 = run_bench(**TINY, out=out, workers=1, stream=log2)
    assert "6 done before, 0 to run" in log2.getvalue()
    assert _files(out) == cells_before
    for n in ("episodes.csv", "summary.csv"):
        assert (out / n).read_text() == before[n]
    assert _without_generated((out / "summary.md").read_text()) == _without_generated(
        before["summary.md"]
    )
    assert r2["aggregates"] == json.loads(json.dumps(r1["aggregates"]).replace("NaN", "null"))
    res = json.loads((out / "results.json").read_text())
    assert res["suite_hash"] == FROZEN["smoke-v1"] and res["frozen_seeds"] is False
    # one row per episode in the CSV
    assert len((out / "episodes.csv").read_text().splitlines()) == 1 + 6 * 2


def test_cell_results_are_independent_of_batching(tmp_path):
    """A cell of two seeds equals the two one-seed cells (nothing leaks across the batch)."""
    both = run_bench(
        **dict(TINY, controllers=["reference"]),
        scenarios=["sensor_noise"],
        out=tmp_path / "a",
        workers=1,
        progress=False,
        plots=False,
    )
    eps = []
    for s in TINY["seeds"]:
        r = run_bench(
            **dict(TINY, controllers=["reference"], seeds=[s]),
            scenarios=["sensor_noise"],
            out=tmp_path / f"s{s}",
            workers=1,
            progress=False,
            plots=False,
        )
        eps += strip_timing(r["cells"][0])["episodes"]
    got = strip_timing(both["cells"][0])["episodes"]
    for a, b in zip(got, eps):
        for k in ("leader_rmse", "formation_rmse", "effort", "estimate_rmse"):
            assert a[k] == pytest.approx(b[k], rel=1e-9, abs=1e-12)


def test_failing_controller_is_recorded_and_bench_goes_on(tmp_path, monkeypatch):
    from wmrf_env.bench import runner

    bad = bc.ControllerSpec("broken", "no_such_kind", {})  # raises when built
    wild = bc.ControllerSpec("wild", "classical", {})  # diverges: full reverse torque
    monkeypatch.setitem(bc.BUILTIN, "broken", bad)
    monkeypatch.setitem(bc.BUILTIN, "wild", wild)

    class Runaway(bc.ClassicalAgent):
        def act(self, state, fv, obs):
            a = super().act(state, fv, obs)
            a[:, 0] = -1.0
            return a

    real_build = runner.build
    monkeypatch.setattr(
        runner,
        "build",
        lambda spec, cfg, B: (
            Runaway(cfg, ClassicalConfig(), B) if spec.name == "wild" else real_build(spec, cfg, B)
        ),
    )
    r = run_bench(
        "smoke",
        ["broken", "wild", "classical"],
        ["train"],
        seeds=[1, 2],
        seconds=2.0,
        out=tmp_path,
        workers=1,
        progress=False,
        plots=False,
    )
    cells = {c["controller"]: c for c in r["cells"]}
    assert cells["broken"]["status"] == "error" and "no_such_kind" in cells["broken"]["error"]
    assert all(e["failed"] for e in cells["broken"]["episodes"])
    assert cells["wild"]["status"] == "ok"
    for e in cells["wild"]["episodes"]:
        assert e["failed"] and e["failure_reason"] == "leader_diverged"
        assert e["leader_rmse"] >= 5.0 and e["settling_time"] == 2.0 and e["steps"] < 200
    assert cells["classical"]["status"] == "ok"
    assert not any(e["failed"] for e in cells["classical"]["episodes"])
    assert any("broken on train" in w for w in r["warnings"])
    # a cell that raised is retried on the next run; finished ones are skipped
    log = io.StringIO()
    run_bench(
        "smoke",
        ["broken", "wild", "classical"],
        ["train"],
        seeds=[1, 2],
        seconds=2.0,
        out=tmp_path,
        workers=1,
        stream=log,
        plots=False,
    )
    assert "2 done before, 1 to run" in log.getvalue()


@pytest.mark.reliability("actions")
def test_non_finite_actions_fail_only_that_episode(tmp_path, monkeypatch):
    from wmrf_env.bench import runner

    real = bc.ClassicalAgent.act

    def act(self, state, fv, obs):
        a = real(self, state, fv, obs)
        a[0] = np.nan
        return a

    monkeypatch.setattr(bc.ClassicalAgent, "act", act)
    cell = plan("smoke", ["classical"], ["train"], seeds=[1, 2], seconds=1.0)[2][0]
    res = runner.run_cell(cell)
    e0, e1 = res["episodes"]
    assert res["status"] == "ok"
    assert e0["failed"] and e0["failure_reason"] == "controller returned non-finite actions"
    assert not e1["failed"]


def test_results_survive_a_failed_write(tmp_path, monkeypatch):
    out = tmp_path / "b"
    run_bench(**TINY, out=out, workers=1, progress=False, plots=False)
    old = (out / "results.json").read_bytes()

    def boom(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        run_bench(**TINY, out=out, workers=1, progress=False, plots=False)
    assert (out / "results.json").read_bytes() == old  # the old complete file
    assert not list(out.glob("*.tmp")) and not list((out / "cells").glob("*.tmp"))


@pytest.mark.reliability("faults")
def test_resume_after_kill(tmp_path):
    """SIGKILL a bench after its first finished cell; the rerun keeps it and completes."""
    out = tmp_path / "b"
    cmd = [
        sys.executable,
        "-m",
        "wmrf_env.cli",
        "bench",
        "--suite",
        "smoke",
        "--controllers",
        "reference,classical",
        "--seconds",
        "3",
        "--workers",
        "1",
        "--no-plots",
        "--out",
        str(out),
    ]
    kill_when(cmd, lambda: bool(list((out / "cells").glob("*.json"))), 120)
    first = _files(out)
    assert 1 <= len(first) < 6, "kill came too late to test resuming"
    for text in first.values():
        json.loads(text)  # every file written is complete
    assert not (out / "results.json").exists()
    log = io.StringIO()
    run_bench(
        "smoke",
        ["reference", "classical"],
        seconds=3.0,
        out=out,
        workers=1,
        stream=log,
        plots=False,
    )
    assert f"{len(first)} done before, {6 - len(first)} to run" in log.getvalue()
    after = _files(out)
    assert len(after) == 6 and all(after[k] == v for k, v in first.items())


def test_local_pool_equals_in_process(tmp_path):
    a = run_bench(**TINY, out=tmp_path / "a", workers=1, progress=False, plots=False)
    b = run_bench(**TINY, out=tmp_path / "b", workers=2, progress=False, plots=False)
    assert [strip_timing(c) for c in a["cells"]] == [strip_timing(c) for c in b["cells"]]


def test_ray_backend_equals_local(tmp_path):
    pytest.importorskip("ray")
    a = run_bench(**TINY, out=tmp_path / "a", workers=1, progress=False, plots=False)
    b = run_bench(**TINY, out=tmp_path / "b", backend="ray", workers=2, progress=False, plots=False)
    assert b["backend"] == "ray"
    assert [strip_timing(c) for c in a["cells"]] == [strip_timing(c) for c in b["cells"]]


# -- measurement channel, controllers --------------------------------------------------------
def test_measurement_delay_and_noise():
    sc = bs.get_suite("smoke").scenario("comm_delay")
    cfg = sc.env_config()
    m = Measurement(sc, cfg, [1, 2])
    assert m.link is not None and not m.noisy
    states = [np.full((2, 6 + 12 + 6), float(k)) for k in range(25)]
    views = [m(s)[1] for s in states]
    assert views[0][0, 0] == 0.0 and views[19][0, 0] == 0.0  # first measurement until D
    assert views[20][0, 0] == 0.0 and views[21][0, 0] == 1.0 and views[24][0, 0] == 4.0
    assert views[24][0, 6] == 24.0  # followers' own states are current
    assert m.link.delay.tolist() == [0.2, 0.2] and m.age.tolist() == [0.2, 0.2]
    ns = bs.get_suite("smoke").scenario("sensor_noise")
    m1, m2 = Measurement(ns, ns.env_config(), [1, 2]), Measurement(ns, ns.env_config(), [1, 2])
    s = np.zeros((2, 24))
    a, b = m1(s)[0], m2(s)[0]
    assert np.array_equal(a, b) and not np.array_equal(a[0], a[1])
    assert np.all(a[:, 3] == 0) and np.all(a[:, 18:] == 0)  # x_v and the reference untouched


def test_kanayama_on_the_reference_commands_the_reference():
    cfg = ClassicalConfig()
    pose = np.array([[1.0, 2.0, 0.3]])
    v = kanayama(pose, pose, np.array([[2.0, 0.2]]), cfg)
    assert np.allclose(v, [[2.0, 0.2]])
    ahead = kanayama(pose, pose + [[np.cos(0.3), np.sin(0.3), 0]], np.array([[0.0, 0.0]]), cfg)
    assert ahead[0, 0] == pytest.approx(cfg.k1) and ahead[0, 1] == pytest.approx(0.0)


def test_classical_pi_anti_windup():
    from wmrf_env.config import make_config

    cfg = make_config("paper", leader_action="torque", step_dt=0.01, n_followers=0)
    pol = ClassicalPolicy(cfg)
    s = np.zeros(6 + 6)
    s[6:9] = [100.0, 0.0, 0.0]  # reference far ahead: v_c huge, torque saturates
    s[9:11] = [2.0, 0.0]
    u = pol.physical(s[None])
    assert np.all(np.abs(u) <= np.asarray(cfg.u_max))
    assert u[0, 0, 0] == cfg.u_max[0]
    for _ in range(50):
        pol.physical(s[None])
    assert pol.integral[0, 0, 0] == pytest.approx(0.0)  # frozen while saturated


def test_follower_view_equal_to_state_changes_nothing():
    from baselines.policy import ReferencePolicy
    from wmrf_env.vector import FormationVectorEnv

    cfg = bs.get_suite("smoke").scenario("train").env_config()
    env = FormationVectorEnv(2, view="formation", config=cfg)
    env.reset(seed=[3, 4])
    p1, p2 = ReferencePolicy(cfg, batch=2), ReferencePolicy(cfg, batch=2)
    for _ in range(30):
        s = env.full_state()
        a1, a2 = p1.physical(s), p2.physical(s, s.copy())
        assert np.array_equal(a1, a2)
        env.step(
            np.concatenate(
                [
                    p1.lscale.to_normalized(a1[:, 0]),
                    p1.fscale.to_normalized(a1[:, 1]),
                    p1.fscale.to_normalized(a1[:, 2]),
                ],
                axis=1,
            )
        )


def test_docs_example_adds_a_controller(monkeypatch, capsys):
    import re

    doc = (Path(__file__).resolve().parents[1] / "docs" / "benchmark.md").read_text()
    (block,) = re.findall(r"```python\n(.*?)```", doc, flags=re.S)
    monkeypatch.setattr(bc, "AGENTS", dict(bc.AGENTS))
    monkeypatch.setattr(bc, "BUILTIN", dict(bc.BUILTIN))
    exec(compile(block, "docs/benchmark.md", "exec"), {"__name__": "__docs__"})
    assert "['hold_still', 'classical'] 6" in capsys.readouterr().out


def test_controller_options_are_typed_and_checked_at_definition():
    spec = bc.ControllerSpec("r", "reference", {"atsmc": {"mu": (5.0, 5.0)}, "limits": True})
    assert isinstance(spec.options, bc.ReferenceOptions)
    assert spec.options.atsmc.mu == (5.0, 5.0) and spec.options.limits is True
    with pytest.raises(ValueError, match="k1"):
        bc.ControllerSpec("c", "classical", {"k1": -1.0})
    with pytest.raises(ValueError, match="unknown key"):
        bc.ControllerSpec("c", "reference", {"bogus": 1})
    custom = bc.ControllerSpec("mine", "my_kind", {"anything": 1})  # a user's kind: as given
    assert custom.options == {"anything": 1}


def test_a_model_trained_with_another_leader_is_refused(tmp_path):
    import zipfile

    run = tmp_path / "run"
    (run / "final").mkdir(parents=True)
    with zipfile.ZipFile(run / "final" / "model.zip", "w") as z:
        z.writestr("data", "{}")
    cfg = {"algo": "ppo", "env": {"preset": "random", "leader_action": "velocity"}}
    (run / "config.json").write_text(json.dumps(cfg))
    with pytest.raises(ValueError, match="'velocity_tracked' leader.*suites run a 'torque'"):
        bc.resolve_controller(str(run))


def test_option_dataclasses_build_nested_mappings():
    o = bc.ReferenceOptions(mpc={"Q": (10.0, 10.0, 1.0)}, follower_mpc={"Np": 20})
    assert o.follower_mpc.Np == 20 and np.diag(o.mpc.Q).tolist() == [10.0, 10.0, 1.0]
    with pytest.raises(TypeError, match="atsmc must be"):
        bc.ReferenceOptions(atsmc=3)
    with pytest.raises(ValueError, match="which must be one of"):
        bc.ModelOptions("/nowhere", which="bogus")


# -- privileged bounds and the headroom table ------------------------------------------------
def _quiet_bench(tmp_path, **kw):
    """``run_bench`` in-process into ``tmp_path / "b"``, without plots or progress lines."""
    return run_bench(
        out=tmp_path / "b", workers=1, plots=False, progress=False, stream=io.StringIO(), **kw
    )


def test_privileged_d_reads_the_plants_d_only_where_it_differs(tmp_path):
    """Oracle: with the nominal d (``train``) the privileged MPC is ``reference_d`` exactly;
    with a randomized d (``mismatch``) it acts differently."""
    r = _quiet_bench(
        tmp_path,
        suite="standard",
        controllers=["reference", "reference_d", "privileged_d_paper"],
        scenarios=["train", "mismatch"],
        seeds=[1],
        seconds=3.0,
    )
    rmse = {(c["controller"], c["scenario"]): c["episodes"][0]["leader_rmse"] for c in r["cells"]}
    assert rmse[("privileged_d_paper", "train")] == rmse[("reference_d", "train")]
    assert rmse[("privileged_d_paper", "mismatch")] != rmse[("reference_d", "mismatch")]
    md = (tmp_path / "b" / "summary.md").read_text()
    assert "## Leader headroom" in md and "(privileged_d_paper)" in md


def test_privileged_disturbance_adds_the_true_disturbance_to_the_leader_torque():
    cfg = bs.get_suite("smoke").scenario("train").env_config(1.0)
    base = bc.build(bc.BUILTIN["privileged_d"], cfg, 2)
    ff = bc.build(bc.BUILTIN["privileged_d_disturbance"], cfg, 2)
    assert ff.privileged == ("d", "disturbance") and base.privileged == ("d",)
    from wmrf_env.vector import FormationVectorEnv

    venv = FormationVectorEnv(2, view="formation", config=cfg)
    obs, _ = venv.reset(seed=[3, 4])
    state = venv.full_state()
    F = np.array([[10.0, -20.0], [200.0, 0.0]])  # N; 200 N drives the sum past the limit
    for agent in (base, ff):
        agent.reset()
        agent.give_privileged(np.array([0.05, 0.05]), F)
    a0, a1 = base.act(state, state, obs), ff.act(state, state, obs)
    want = np.clip(a0[:, :2] + F / np.asarray(cfg.u_max), -1.0, 1.0)
    np.testing.assert_allclose(a1[:, :2], want)
    np.testing.assert_array_equal(a1[:, 2:], a0[:, 2:])  # the followers are untouched
    assert a1[1, 0] == 1.0


def test_privileged_options_are_checked():
    with pytest.raises(ValueError, match="privileged must be distinct entries"):
        bc.ReferenceOptions(privileged=("mass",))
    with pytest.raises(ValueError, match="privileged must be distinct entries"):
        bc.ReferenceOptions(privileged=("d", "d"))
    assert not set(bc.ON_REQUEST) - set(bc.BUILTIN)
    assert not any(getattr(bc.BUILTIN[n].options, "privileged", ()) for n in bc.DEFAULT_CONTROLLERS)


def test_headroom_table_by_hand():
    from wmrf_env.bench.report import headroom

    def cell(ctrl, failed, priv=()):
        eps = [{"failed": f} for f in failed]
        spec = {"options": {"privileged": list(priv)}}
        return {"controller": ctrl, "scenario": "s", "episodes": eps, "controller_spec": spec}

    def agg(ctrl, iqm):
        return {"controller": ctrl, "scenario": "s", "metric": "leader_rmse", "n": 2, "iqm": iqm}

    result = {
        "scenarios": ["s"],
        "controllers": ["reference", "good", "fails", "bound", "bound_fails"],
        "cells": [
            cell("reference", [0, 0]),
            cell("good", [0, 0]),
            cell("fails", [1, 0]),  # lower IQM but a failure: not the best
            cell("bound", [0, 0], ("d",)),
            cell("bound_fails", [0, 1], ("d",)),
        ],
        "aggregates": [
            agg("reference", 0.020),
            agg("good", 0.004),
            agg("fails", 0.001),
            agg("bound", 0.003),
            agg("bound_fails", 0.0001),
        ],
    }
    (h,) = headroom(result)
    assert (h["best_deployable"], h["best_privileged"]) == ("good", "bound")
    assert h["captured"] == pytest.approx((0.020 - 0.004) / (0.020 - 0.003))
    assert h["left"] == pytest.approx(-0.25)
    result["controllers"].remove("reference")
    assert headroom(result) == []  # no reference: no table


def test_link_scenarios_feed_the_predictor_its_packet_age(tmp_path):
    """The bench hands each agent the held packet's age (the stamped predictor cannot act
    without it); extrapolating over it removes most of the delay's lag."""
    sc = bs.get_suite("standard-v2").scenario("comm_jitter")
    m = Measurement(sc, sc.env_config(1.0), [1, 2])
    ages = []
    for k in range(40):
        m(np.full((2, 6 + 12 + 6), float(k)))
        ages.append(m.age.copy())
    ages = np.array(ages[30:])
    assert np.all((ages >= 0.1 - 1e-12) & (ages <= 0.3 + 1e-12))  # delay 0.1 + U[0, 0.2]
    r = _quiet_bench(
        tmp_path,
        suite="standard-v2",
        controllers=["reference_smooth", "reference_predictor_stamped"],
        scenarios=["comm_jitter"],
        seeds=[100001],
        seconds=8.0,
    )
    assert all(c["status"] == "ok" for c in r["cells"])  # horizon="age" got its ages
    fr = {c["controller"]: c["episodes"][0]["formation_rmse"] for c in r["cells"]}
    # as received the followers lag ~0.15 s x 2 m/s; extrapolated, a fraction of it
    assert (
        fr["reference_smooth"] > 0.1
        and fr["reference_predictor_stamped"] < 0.3 * fr["reference_smooth"]
    )


def test_link_and_predictor_inputs_name_the_parameter():
    with pytest.raises(ValueError, match="scenario 'x': comm_dropout must lie in"):
        bs.Scenario("x", "", {}, (1,), comm_dropout=1.0)
    with pytest.raises(ValueError, match="privileged must be a list"):
        bc.ReferenceOptions(privileged="disturbance")
    from baselines.predictor import LeaderPredictor, PredictorConfig

    with pytest.raises(ValueError, match="max_accel must be two numbers"):
        PredictorConfig(max_accel=4.0)
    with pytest.raises(ValueError, match="accel_window must be 0 or at least the env step"):
        LeaderPredictor(PredictorConfig(accel_window=0.004), 0.01, 1)
    from wmrf_env.config import make_config

    with pytest.raises(ValueError, match="leader_link needs followers"):
        make_config(n_followers=0, leader_link={"delay": 0.1})
    cfg = make_config(follower_dynamics="torque", follower_action="torque")
    from baselines.policy import ReferencePolicy

    with pytest.raises(ValueError, match="predictor.guard caps velocity commands"):
        ReferencePolicy(cfg, predictor=PredictorConfig(guard=0.5))


def test_the_predictors_recovery_keeps_the_formation_the_mpc_loses(tmp_path, monkeypatch):
    """Oracle: on seed 100029 the leader speeds up from rest to ~3.8 m/s and the plain
    follower MPC, linearised at its slot, loses the formation within 2 s; the predictor's
    recovery mode (Kanayama's law far from the slot) keeps it, and without a delay the
    predictor's followers see the leader as the reference's do."""
    smooth = bc.resolve_controller("reference_smooth")
    rec = bc.ControllerSpec(
        "smooth_recovery", "reference", dataclasses.replace(smooth.options, recovery={})
    )
    monkeypatch.setitem(bc.BUILTIN, "smooth_recovery", rec)
    r = _quiet_bench(
        tmp_path,
        suite="standard-v2",
        controllers=["reference_smooth", "smooth_recovery", "reference_predictor"],
        scenarios=["train"],
        seeds=[100029],
        seconds=3.0,
    )
    ep = {c["controller"]: c["episodes"][0] for c in r["cells"]}
    assert ep["reference_smooth"]["failure_reason"] == "formation_lost"
    assert ep["smooth_recovery"]["failure_reason"] == ""
    assert ep["reference_predictor"]["failure_reason"] == ""


@pytest.mark.reliability("files")
@pytest.mark.parametrize(
    "damage",
    [
        lambda cell: "[1]",  # valid JSON, not an object
        lambda cell: json.dumps({"key": cell["key"], "status": "ok"}),  # no episodes
        lambda cell: json.dumps(  # a hand-edited metric: the digest no longer matches
            {**cell, "episodes": [{**cell["episodes"][0], "leader_rmse": 999.0}]}
        ),
        lambda cell: json.dumps({k: v for k, v in cell.items() if k != "digest"}),
        lambda cell: "\udcff",  # not UTF-8 once written with surrogateescape
    ],
)
def test_damaged_cell_files_are_recomputed_and_said(tmp_path, damage):
    kw = dict(suite="smoke", controllers=["classical"], scenarios=["train"], seeds=[5], seconds=1.0)
    first = _quiet_bench(tmp_path, **kw)
    (f,) = (tmp_path / "b" / "cells").glob("*.json")
    cell = json.loads(f.read_text())
    f.write_bytes(damage(cell).encode("utf-8", "surrogateescape"))
    log = io.StringIO()
    again = run_bench(out=tmp_path / "b", workers=1, plots=False, stream=log, **kw)
    assert "recomputing 1 cell file(s) that failed their check" in log.getvalue()
    assert f.name in log.getvalue() and "0 done before, 1 to run" in log.getvalue()
    assert strip_timing(again["cells"][0]) == strip_timing(first["cells"][0])
    assert json.loads(f.read_text())["episodes"][0]["leader_rmse"] != 999.0
    # an intact file is used again, silently
    log = io.StringIO()
    run_bench(out=tmp_path / "b", workers=1, plots=False, stream=log, **kw)
    assert "recomputing" not in log.getvalue() and "1 done before" in log.getvalue()


@pytest.mark.reliability("overwrite")
def test_a_subset_run_keeps_the_folders_fuller_report(tmp_path):
    """A rerun of one controller into a folder holding a two-controller run: summary.md,
    episodes.csv and results.json still hold both (the other's cells kept, not rerun)."""
    kw = dict(suite="smoke", scenarios=["train"], workers=1, plots=False, out=tmp_path / "b")
    full = run_bench(controllers=["classical", "reference"], progress=False, **kw)
    log = io.StringIO()
    sub = run_bench(controllers=["classical"], stream=log, **kw)
    assert "keeps 1 cell(s) of an earlier run" in log.getvalue()
    assert sub["controllers"] == ["classical", "reference"]
    assert [strip_timing(c) for c in sub["cells"]] == [strip_timing(c) for c in full["cells"]]
    text = (tmp_path / "b" / "summary.md").read_text()
    assert "| reference |" in text and "| classical |" in text
    assert "reference" in (tmp_path / "b" / "episodes.csv").read_text()
    saved = json.loads((tmp_path / "b" / "results.json").read_text())
    assert saved["controllers"] == ["classical", "reference"]


def test_summary_plot_axes_are_linear_unless_values_span_orders_of_magnitude():
    """Oracle: the span rule of axis_scale; a 2 % spread (the log axes' 2.02e-2 ticks) is
    linear, 1.3 mm next to 95 mm is log; zeros and NaN (no data) do not count."""
    from wmrf_env.stats import axis_scale

    assert axis_scale(np.array([0.0202, 0.0206, np.nan])) == "linear"
    assert axis_scale(np.array([1.3, 95.5])) == "log"
    assert axis_scale(np.array([0.0, 0.0, 5.0])) == "linear"
    assert axis_scale(np.array([np.nan])) == "linear"
    assert (
        axis_scale(np.array([1.0, 20.0])) == "linear" and axis_scale(np.array([1.0, 21.0])) == "log"
    )

"""Closed-loop paper scenario, its metrics and the ``wmrf paper`` command."""

from __future__ import annotations

import json

import numpy as np
import pytest

from baselines.paper import VARIANTS, claims_table, measure, settling_time
from baselines.scenario import ScenarioConfig, initial_follower_poses, paper_scenario, simulate
from wmrf_env.formation import poses_to_formation


@pytest.fixture(scope="module")
def paper_runs():
    return {c: simulate(paper_scenario(c)) for c in (True, False)}


def test_initial_state_follows_paper(paper_runs):
    res = paper_runs[True]
    np.testing.assert_allclose(res.leader[0, :3], [11.0, -1.0, np.pi / 7])
    np.testing.assert_allclose(res.leader_error[0], [1.0, -1.0, np.pi / 7], atol=1e-12)
    X0 = poses_to_formation(res.leader[0, None, :3], res.followers[0], 0.1)
    np.testing.assert_allclose(
        X0, [[3, 7 * np.pi / 12, np.pi / 10], [3, -7 * np.pi / 12, -np.pi / 10]]
    )
    assert np.all(res.leader[0, 4:] == 0.0)


def test_paper_bound_leader_errors_within_005_after_5s(paper_runs):
    # Fig. 5 bound: errors within 0.05 after about 5 s.
    res = paper_runs[True]
    assert np.abs(res.leader_error[res.t >= 5.0]).max() <= 0.05
    # Fig. 7: formation distance error small
    assert np.abs(res.formation_error[res.t >= 5.0][..., 0]).max() <= 0.05


def test_all_solves_succeed_in_paper_scenario(paper_runs):
    d = paper_runs[True].diagnostics
    assert d["leader_mpc"]["status_counts"] == {"solved": 400}
    for f in d["follower_mpc"]:
        assert f["status_counts"] == {"solved": 400}
        assert f["fallback_counts"] == {"shifted_plan": 0, "safe_stop": 0}


def test_without_compensation_estimate_is_zero_and_with_it_is_not(paper_runs):
    assert np.all(paper_runs[False].inner["F_hat"] == 0.0)
    assert np.abs(paper_runs[True].inner["F_hat"]).max() > 0.5


def test_compensation_matters_when_switching_gain_is_below_the_bumps():
    v = {x.name: x for x in VARIANTS}["small_Kv"]
    dev = {}
    for comp in (True, False):
        m = measure(simulate(v.config(comp)))
        dev[comp] = m["bumps"]["f_v"]["position_deviation_max_m"]
    assert dev[False] > 3.0 * dev[True]


def test_leader_model_with_d_removes_steady_offset():
    base = simulate(paper_scenario(True, duration=15.0))
    with_d = simulate(
        paper_scenario(True, duration=15.0, mpc=paper_scenario().mpc.__class__(include_d=True))
    )
    late = base.t >= 8.0
    off_base = np.hypot(*base.leader_error[late, :2].T).max()
    off_d = np.hypot(*with_d.leader_error[late, :2].T).max()
    assert (
        off_base > 0.01
    )  # the ~0.02 m offset of the point-mass model (docs/paper-reproduction.md)
    assert off_d < 0.3 * off_base


def test_closed_loop_is_deterministic():
    a = simulate(paper_scenario(True, duration=3.0))
    b = simulate(paper_scenario(True, duration=3.0))
    assert np.array_equal(a.leader, b.leader)
    assert np.array_equal(a.followers, b.followers)
    for k in a.inner:
        assert np.array_equal(a.inner[k], b.inner[k])


def test_settling_time_hand_computed():
    t = np.arange(6.0)
    e = np.array([[1.0], [0.5], [0.01], [0.2], [0.01], [0.0]])
    assert settling_time(t, e, 0.05) == 4.0
    assert settling_time(t, np.zeros((6, 1)), 0.05) == 0.0
    assert settling_time(t, np.ones((6, 1)), 0.05) is None


def test_measure_and_claims_structure(paper_runs):
    m = {"paper": {"with": measure(paper_runs[True]), "without": measure(paper_runs[False])}}
    rows = claims_table(m, "paper")
    assert len(rows) == 11
    assert all(isinstance(r["holds"], bool) for r in rows)
    b = m["paper"]["with"]["bumps"]["f_v"]
    # oracle: the peak estimate error can't exceed the bump plus the sinusoid and bias
    assert (
        0.0
        < b["estimate_error_peak_N"]
        <= 20.4 + 1e-9 + abs(paper_runs[True].inner["F_hat"][:, 0]).max()
    )


def test_initial_follower_poses_round_trip():
    cfg = ScenarioConfig()
    fp = initial_follower_poses(cfg)
    X = poses_to_formation(np.asarray(cfg.leader_pose)[None], fp, cfg.plant.d)
    np.testing.assert_allclose(X, cfg.initial_formation, atol=1e-12)


@pytest.mark.parametrize(
    "kw,field",
    [
        (dict(duration=0.0), "duration"),
        (dict(integrator="rk45"), "method"),
        (dict(follower_substeps=0), "follower_substeps"),
        (dict(desired=((1.0, 0.0),)), "desired"),
        (dict(initial_formation=((3.0, 0.0, 0.0),)), "initial_formation"),
        (dict(follower_u_ref=((1.0, 0.0),)), "follower_u_ref"),
    ],
)
def test_invalid_scenario_names_field(kw, field):
    with pytest.raises(ValueError, match=field):
        ScenarioConfig(**kw)


def test_unknown_keys_rejected_by_from_mapping():
    from wmrf_env._validation import from_mapping

    with pytest.raises(ValueError, match="bogus"):
        from_mapping(ScenarioConfig, {"duration": 5.0, "bogus": 1})


def test_cli_paper_json_and_files(tmp_path, capsys):
    from wmrf_env.cli import main

    rc = main(["paper", "--variants", "paper", "--no-figures", "--json", "--out", str(tmp_path)])
    assert rc == 0
    payload = json.loads(capsys.readouterr().out)
    assert set(payload["metrics"]["paper"]) == {"with", "without"}
    on_disk = json.loads((tmp_path / "metrics.json").read_text())
    assert on_disk["claims"] == payload["claims"]
    text = (tmp_path / "claims.md").read_text()
    assert "| claim | paper | measured | holds |" in text


def test_cli_rejects_unknown_variant(tmp_path, capsys):
    from wmrf_env.cli import main

    assert main(["paper", "--variants", "nope", "--out", str(tmp_path)]) == 2
    assert "nope" in capsys.readouterr().err


def test_cli_paper_writes_figures(tmp_path):
    pytest.importorskip("matplotlib")
    from wmrf_env.cli import main

    assert main(["paper", "--variants", "paper", "--out", str(tmp_path)]) == 0
    pngs = sorted(p.name for p in tmp_path.glob("*.png"))
    assert len(pngs) == 11 and "fig13_with_without_paper.png" in pngs  # fig14 needs small_Kv
    assert all((tmp_path / p).stat().st_size > 10_000 for p in pngs)


def test_cli_version_and_package_metadata(capsys):
    import importlib.metadata

    import wmrf_env
    from wmrf_env.cli import main

    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0
    assert capsys.readouterr().out.strip() == f"wmrf-env {wmrf_env.__version__}"
    # one version: pyproject takes it from the package
    assert importlib.metadata.version("wmrf-env") == wmrf_env.__version__


def test_wmrf_paper_lists_its_variants(capsys, tmp_path):
    from baselines.paper import VARIANTS
    from wmrf_env.cli import main

    assert main(["paper", "--list", "--out", str(tmp_path / "never")]) == 0
    out = capsys.readouterr().out
    assert all(f"  {v.name} " in out and v.description in out for v in VARIANTS)
    assert not (tmp_path / "never").exists()  # nothing run, nothing written


def test_lateral_integral_action_removes_the_steady_offset():
    import gymnasium as gym

    import wmrf_env  # noqa: F401
    from baselines.policy import ReferencePolicy

    lat = {}
    for k in (0.0, 2.0):
        env = gym.make("wmrf_env/LeaderTracking-v1", preset="paper", episode_seconds=30.0)
        policy = ReferencePolicy(env.unwrapped.config, lateral_integral=k)
        env.reset(seed=0)
        errs = []
        for _ in range(3000):
            s = env.unwrapped.full_state()
            _, _, term, trunc, info = env.step(policy.act_flat(s))
            e, th = info["tracking_error"], s[2]
            errs.append(-np.sin(th) * e[0] + np.cos(th) * e[1])
            if term or trunc:
                break
        lat[k] = np.mean(np.abs(errs[2000:]))  # the last 10 s
    assert lat[0.0] > 0.015  # the point-mass MPC's steady lateral offset (~2 cm)
    assert lat[2.0] < 0.3 * lat[0.0]
    with pytest.raises(ValueError, match="lateral_integral"):
        ReferencePolicy(env.unwrapped.config, lateral_integral=-1.0)


def test_the_centred_average_has_no_sagging_ends():
    """Oracle: a constant stays constant to the last sample (zero padding made it sag), and a
    ramp's average sits on the ramp at the window's mean time."""
    from baselines.plots import centred_average

    t = np.arange(1000) * 1e-3
    x = np.stack([np.full(1000, 3.0), 2.0 * t], axis=1)
    tc, avg = centred_average(t, x, 100)
    assert len(tc) == len(avg) == 901
    np.testing.assert_allclose(avg[:, 0], 3.0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(avg[:, 1], 2.0 * tc, rtol=0, atol=1e-12)
    assert tc[0] == pytest.approx(0.0495) and tc[-1] == pytest.approx(0.9495)


def test_the_leader_error_figure_zooms_on_the_paper_bumps(tmp_path):
    """Under (33) the zoom panels are t >= 5 s and the windows of the bumps at t_v = 12 s and
    t_w = 22 s; another disturbance gets the t >= 5 s panel only."""
    pytest.importorskip("matplotlib")
    from dataclasses import replace

    import matplotlib.image as mpimg

    from baselines.plots import _bump_times, fig_leader_errors
    from wmrf_env.disturbances import NoDisturbance

    cfg = replace(paper_scenario(True), duration=25.0)
    res = simulate(cfg)
    assert _bump_times(res) == [(12.0, "longitudinal"), (22.0, "steering")]
    plain = simulate(replace(cfg, disturbance=NoDisturbance(), duration=6.0))
    assert _bump_times(plain) == []
    a = mpimg.imread(fig_leader_errors(res, "with bumps", tmp_path / "a.png"))
    b = mpimg.imread(fig_leader_errors(plain, "without", tmp_path / "b.png"))
    assert a.shape == b.shape  # the same layout: one row of zoom panels either way


@pytest.mark.parametrize("n", [1, 2, 7, 100])
def test_the_moving_average_is_the_edge_padded_convolution(n):
    """``paper._moving_average`` (a running sum) against the centred convolution with a box
    of ``n`` samples over the edge-padded signal (oracle: ``np.convolve``)."""
    from baselines.paper import _moving_average

    x = np.random.default_rng(n).normal(0.0, 10.0, 4001)
    pad = np.pad(x, (n // 2, n - 1 - n // 2), mode="edge")
    expected = np.convolve(pad, np.ones(n) / n, mode="valid")
    got = _moving_average(x, n)
    assert got.shape == x.shape
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)
    # a non-finite sample spoils only the windows that contain it, as in the convolution
    x[2000] = np.inf
    pad = np.pad(x, (n // 2, n - 1 - n // 2), mode="edge")
    with np.errstate(invalid="ignore"):
        expected = np.convolve(pad, np.ones(n) / n, mode="valid")
        got = _moving_average(x, n)
    np.testing.assert_array_equal(np.isfinite(got), np.isfinite(expected))
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)

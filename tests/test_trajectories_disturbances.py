"""Reference trajectories (eq. (32) and friends) against finite differences and closed forms;
disturbances (eq. (33), randomized draws, friction) against hand-written formulas and bounds."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from wmrf_env.disturbances import (
    ConstantDisturbance,
    CoulombViscous,
    DisturbanceRanges,
    GaussianBumps,
    NoDisturbance,
    PaperDisturbance,
    SinusoidDisturbance,
    SumDisturbance,
    sample_disturbance,
    split_disturbance,
)
from wmrf_env.formation import wrap_angle
from wmrf_env.trajectories import (
    TRAJECTORIES,
    Circle,
    FigureEight,
    Line,
    RandomSmooth,
)


def _global_rng_state() -> np.ndarray:
    """The legacy global RNG's key; the code under test must never advance it."""
    return np.random.get_state()[1].copy()  # noqa: NPY002


# =========================================================================== trajectories

TRAJS = {
    "circle": Circle(),
    "circle_cw": Circle(cx=-3.0, cy=2.0, radius=4.0, rate=-0.35),
    "figure_eight": FigureEight(),
    "figure_eight_fast": FigureEight(cx=1.0, cy=-2.0, a=6.0, b=3.0, rate=0.4),
    "line": Line(x0=1.0, y0=-2.0, heading=2.5, speed=1.3),
    "random_smooth": RandomSmooth.from_rng(np.random.default_rng(0)),
    "random_smooth_7": RandomSmooth.from_rng(np.random.default_rng(7), n_modes=5, speed=1.0),
}


@pytest.mark.parametrize("name", list(TRAJS))
def test_trajectory_derivatives_match_finite_differences(name):
    traj = TRAJS[name]
    t = np.linspace(0.0, 200.0, 801)
    h = 1e-4
    s, sp, sm = traj(t), traj(t + h), traj(t - h)
    assert s.pose.shape == (801, 3) and s.vel.shape == (801, 2) and s.acc.shape == (801, 2)
    # velocity of the position: speed and heading
    dp = (sp.pose[:, :2] - sm.pose[:, :2]) / (2 * h)
    assert_allclose(s.vel[:, 0], np.hypot(dp[:, 0], dp[:, 1]), rtol=0, atol=1e-6)
    assert_allclose(wrap_angle(s.pose[:, 2] - np.arctan2(dp[:, 1], dp[:, 0])), 0.0, atol=1e-6)
    # heading rate (heading differences wrapped)
    w_fd = wrap_angle(sp.pose[:, 2] - sm.pose[:, 2]) / (2 * h)
    assert_allclose(s.vel[:, 1], w_fd, rtol=0, atol=1e-6)
    # rates of the reference velocities
    assert_allclose(s.acc, (sp.vel - sm.vel) / (2 * h), rtol=0, atol=1e-6)


@pytest.mark.parametrize("name", ["figure_eight", "random_smooth"])
def test_trajectory_headings_are_wrapped(name):
    s = TRAJS[name](np.linspace(0, 500, 5001))
    assert np.all(s.pose[:, 2] > -np.pi) and np.all(s.pose[:, 2] <= np.pi)


def test_circle_is_eq_32():
    """x = 10 + 10 sin(0.2 t), y = 10 - 10 cos(0.2 t), theta = 0.2 t, v_r = 2, w_r = 0.2."""
    c = Circle()
    t = np.array([0.0, 1.0, 7.5, 10 * np.pi, 57.3, 200.0])
    s = c(t)
    assert_allclose(s.pose[:, 0], 10.0 + 10.0 * np.sin(0.2 * t), rtol=1e-15, atol=1e-14)
    assert_allclose(s.pose[:, 1], 10.0 - 10.0 * np.cos(0.2 * t), rtol=1e-15, atol=1e-14)
    assert_allclose(s.pose[:, 2], 0.2 * t, rtol=1e-15)  # continuous, not wrapped
    assert_allclose(s.vel, np.tile([2.0, 0.2], (t.size, 1)), rtol=1e-15)
    assert_array_equal(s.acc, 0.0)
    # starts at (10, 0) heading along +x, and is at (20, 10) heading +y a quarter turn later
    assert_allclose(c(0.0).pose, [10.0, 0.0, 0.0], atol=1e-15)
    assert_allclose(c(2.5 * np.pi).pose, [20.0, 10.0, np.pi / 2], atol=1e-13)
    # every point is on the circle of radius 10 about (10, 10)
    assert_allclose(np.hypot(s.pose[:, 0] - 10.0, s.pose[:, 1] - 10.0), 10.0, rtol=1e-14)


def test_line_closed_form():
    ln = Line(x0=1.0, y0=-2.0, heading=2.5, speed=1.3)
    t = np.array([0.0, 0.5, 3.0, 40.0])
    s = ln(t)
    assert_allclose(s.pose[:, 0], 1.0 + 1.3 * np.cos(2.5) * t, rtol=1e-15)
    assert_allclose(s.pose[:, 1], -2.0 + 1.3 * np.sin(2.5) * t, rtol=1e-15)
    assert_array_equal(s.pose[:, 2], 2.5)
    assert_array_equal(s.vel, np.tile([1.3, 0.0], (4, 1)))
    assert_array_equal(s.acc, 0.0)


def test_figure_eight_closed_form():
    f = FigureEight(cx=1.0, cy=-2.0, a=6.0, b=3.0, rate=0.4)
    t = np.array([0.0, 1.0, 3.0, 11.0])
    s = f(t)
    assert_allclose(s.pose[:, 0], 1.0 + 6.0 * np.sin(0.4 * t), rtol=1e-15)
    assert_allclose(s.pose[:, 1], -2.0 + 1.5 * np.sin(0.8 * t), rtol=1e-15)
    # at the crossing point (t = 0) it heads up-right with slope (b W)/(a W)
    assert_allclose(s.pose[0], [1.0, -2.0, np.arctan2(3.0, 6.0)], rtol=1e-15)
    # periodic with period 2 pi / W
    assert_allclose(f(t + 2 * np.pi / 0.4).pose, s.pose, atol=1e-12)


@pytest.mark.parametrize("name", list(TRAJS))
def test_trajectory_shapes(name):
    traj = TRAJS[name]
    s = traj(3.0)
    assert s.pose.shape == (3,) and s.vel.shape == (2,) and s.acc.shape == (2,)
    s2 = traj(np.full((4, 5), 3.0))
    assert s2.pose.shape == (4, 5, 3) and s2.vel.shape == (4, 5, 2) and s2.acc.shape == (4, 5, 2)
    assert_allclose(s2.pose[2, 3], s.pose, rtol=1e-15)
    assert_allclose(traj([3.0]).vel[0], s.vel, rtol=1e-15)


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4, 5, 6, 7, 8, 9])
def test_random_smooth_speed_stays_positive(seed):
    traj = RandomSmooth.from_rng(np.random.default_rng(seed))
    s = traj(np.linspace(0.0, 200.0, 20001))
    # x' >= speed - sum |a_k| W_k >= 0.5 speed, hence v >= 0.5 speed > 0
    assert np.all(s.vel[:, 0] >= 0.5 * traj.speed - 1e-12)
    assert sum(abs(a) * w for a, w in zip(traj.amps_x, traj.freqs)) <= 0.5 * traj.speed + 1e-12
    assert all(0.2 * 0.3 <= w <= 0.3 for w in traj.freqs)


def test_random_smooth_reproducible_and_seed_dependent():
    a = RandomSmooth.from_rng(np.random.default_rng(0))
    b = RandomSmooth.from_rng(np.random.default_rng(0))
    c = RandomSmooth.from_rng(np.random.default_rng(1))
    assert a == b
    t = np.linspace(0, 200, 401)
    for fa, fb in zip(a(t), b(t)):
        assert np.array_equal(fa, fb)
    assert a != c
    assert not np.allclose(a(t).pose, c(t).pose)
    # all randomness comes from the Generator passed in, never the global RNG
    before = _global_rng_state()
    rng = np.random.default_rng(0)
    RandomSmooth.from_rng(rng)
    assert np.array_equal(_global_rng_state(), before)
    assert rng.uniform() != np.random.default_rng(0).uniform()  # the Generator was advanced


@pytest.mark.parametrize(
    "factory, field",
    [
        (lambda: Circle(radius=0.0), "radius"),
        (lambda: Circle(radius=-1.0), "radius"),
        (lambda: Circle(radius=float("nan")), "radius"),
        (lambda: Circle(rate=0.0), "rate"),
        (lambda: Circle(rate=float("inf")), "rate"),
        (lambda: Circle(cx=float("nan")), "cx"),
        (lambda: Line(speed=0.0), "speed"),
        (lambda: Line(heading=float("nan")), "heading"),
        (lambda: FigureEight(a=0.0), "a"),
        (lambda: FigureEight(b=-1.0), "b"),
        (lambda: FigureEight(rate=0.0), "rate"),
        (lambda: RandomSmooth(amps_x=(1.0,), freqs=()), "amps_x"),
        (
            lambda: RandomSmooth(
                amps_x=(10.0,), amps_y=(0,), freqs=(1.0,), phases_x=(0,), phases_y=(0,)
            ),
            "amps_x",
        ),
        (lambda: RandomSmooth(speed=-1.0), "speed"),
        (lambda: RandomSmooth.from_rng(np.random.default_rng(0), n_modes=0), "n_modes"),
        (lambda: RandomSmooth.from_rng(np.random.default_rng(0), max_rate=0.0), "max_rate"),
    ],
)
def test_trajectory_validation(factory, field):
    with pytest.raises(ValueError, match=rf"{field}\b"):
        factory()


def test_trajectory_registry():
    assert TRAJECTORIES["circle"] is Circle and TRAJECTORIES["line"] is Line
    assert TRAJECTORIES["figure_eight"] is FigureEight


# =========================================================================== disturbances


def eq33(t):
    """Eq. (33) written out: channel 0 bump at 12 s, channel 1 bump at 22 s, h = 0.5 s."""
    base = 0.2 + 0.2 * np.sin(2.0 * t)
    return np.stack(
        [
            base + 20.0 * np.exp(-((t - 12.0) ** 2) / (2 * 0.5**2)),
            base + 20.0 * np.exp(-((t - 22.0) ** 2) / (2 * 0.5**2)),
        ],
        axis=-1,
    )


def test_paper_disturbance_is_eq_33():
    dist = PaperDisturbance()
    vel = np.zeros((3, 2))
    for t in [0.0, 1.3, 11.5, 12.0, 12.7, 17.0, 22.0, 22.4, 30.0]:
        out = dist(t, vel)
        assert out.shape == (3, 2)
        assert_allclose(out, np.tile(eq33(t), (3, 1)), rtol=1e-14, atol=1e-14)
    # peak values by hand: at 12 s channel 0 carries the 20 N bump
    assert_allclose(dist(12.0, vel)[0, 0], 0.2 + 0.2 * np.sin(24.0) + 20.0, rtol=1e-14)
    assert_allclose(dist(22.0, vel)[0, 1], 0.2 + 0.2 * np.sin(44.0) + 20.0, rtol=1e-14)
    # independent of the velocity
    assert_array_equal(dist(12.3, np.ones((3, 2)) * 7), dist(12.3, vel))


def test_paper_disturbance_shapes():
    dist = PaperDisturbance()
    t = np.array([0.0, 11.9, 12.0, 21.7, 22.0])
    out = dist(t, np.zeros((5, 2)))
    assert out.shape == (5, 2)
    assert_allclose(out, eq33(t), rtol=1e-14, atol=1e-14)
    out.fill(0.0)  # a fresh writable array
    assert dist(0.5, np.zeros((4, 2))).shape == (4, 2)
    assert NoDisturbance()(t, np.zeros((5, 2))).shape == (5, 2)
    assert_array_equal(NoDisturbance()(1.0, np.ones((4, 2))), np.zeros((4, 2)))


def test_paper_disturbance_validation():
    with pytest.raises(ValueError, match=r"^h must"):
        PaperDisturbance(h=0.0)
    with pytest.raises(ValueError, match=r"^bump_amp must"):
        PaperDisturbance(bump_amp=float("nan"))


RANGES = DisturbanceRanges(
    constant=(-0.3, 0.7),
    sin_amp=(0.1, 0.4),
    sin_freq=(0.5, 3.0),
    n_sin=2,
    n_bumps=(1, 3),
    bump_amp=(5.0, 20.0),
    bump_width=(0.25, 1.0),
    bump_time=(5.0, 35.0),
    coulomb=(0.1, 0.5),
    viscous=(0.0, 0.2),
    v_eps=0.02,
)


def _assert_in_range(x, rng_pair, name):
    lo, hi = rng_pair
    assert np.all(x >= lo) and np.all(x <= hi), name
    span = hi - lo
    # 10,000+ uniform draws cover the range: the extremes are within 2 % of its ends
    assert x.min() <= lo + 0.02 * span and x.max() >= hi - 0.02 * span, name


def test_sample_disturbance_parameters_within_ranges():
    B = 10_000
    dist = sample_disturbance(np.random.default_rng(0), RANGES, B)
    assert isinstance(dist, SumDisturbance)
    const, sins, bumps, fric = dist.terms
    assert isinstance(const, ConstantDisturbance) and const.value.shape == (B, 2)
    _assert_in_range(const.value, RANGES.constant, "constant")
    assert isinstance(sins, SinusoidDisturbance)
    assert sins.amp.shape == sins.freq.shape == sins.phase.shape == (B, 2, 2)
    _assert_in_range(sins.amp, RANGES.sin_amp, "sin_amp")
    _assert_in_range(sins.freq, RANGES.sin_freq, "sin_freq")
    _assert_in_range(sins.phase, (-np.pi, np.pi), "phase")
    assert isinstance(bumps, GaussianBumps) and bumps.amp.shape == (B, 2, 3)
    active = bumps.amp != 0.0
    _assert_in_range(bumps.amp[active], RANGES.bump_amp, "bump_amp")
    _assert_in_range(bumps.center, RANGES.bump_time, "bump_time")
    _assert_in_range(bumps.width, RANGES.bump_width, "bump_width")
    # the active bumps are a prefix whose length is uniform on {1, 2, 3}
    n_active = active.sum(-1)
    assert_array_equal(active, np.arange(3) < n_active[..., None])
    counts = np.bincount(n_active.ravel(), minlength=4)
    assert counts[0] == 0
    assert np.all(np.abs(counts[1:] / n_active.size - 1 / 3) < 0.02), counts
    assert isinstance(fric, CoulombViscous) and fric.velocity_dependent
    assert fric.v_eps == 0.02
    _assert_in_range(fric.coulomb, RANGES.coulomb, "coulomb")
    _assert_in_range(fric.viscous, RANGES.viscous, "viscous")
    # the draws are independent across the batch and the two channels
    assert abs(np.corrcoef(const.value[:, 0], const.value[:, 1])[0, 1]) < 0.05


def test_sample_disturbance_bounded_by_range_maxima():
    B = 10_000
    dist = sample_disturbance(np.random.default_rng(1), RANGES, B)
    vmax = 1.5
    vel = np.random.default_rng(2).uniform(-vmax, vmax, (B, 2))
    amax = lambda r: max(abs(r[0]), abs(r[1]))
    bound = (
        amax(RANGES.constant)
        + RANGES.n_sin * amax(RANGES.sin_amp)
        + RANGES.n_bumps[1] * amax(RANGES.bump_amp)
        + amax(RANGES.coulomb)
        + amax(RANGES.viscous) * vmax
    )
    peak = 0.0
    for t in np.linspace(0.0, 40.0, 81):
        F = dist(t, vel)
        assert F.shape == (B, 2)
        assert np.all(np.isfinite(F))
        peak = max(peak, np.abs(F).max())
    assert peak <= bound
    assert peak >= 0.5 * bound  # the bound is not vacuous: bumps do reach it in 10,000 draws


def test_sample_disturbance_default_ranges_and_switching_terms_off():
    dist = sample_disturbance(np.random.default_rng(3), DisturbanceRanges(), 50)
    kinds = [type(t) for t in dist.terms]
    assert kinds == [ConstantDisturbance, SinusoidDisturbance, GaussianBumps]  # no friction
    assert not dist.velocity_dependent
    off = DisturbanceRanges(constant=(0, 0), n_sin=0, n_bumps=(0, 0))
    dist = sample_disturbance(np.random.default_rng(3), off, 50)
    assert [type(t) for t in dist.terms] == [ConstantDisturbance]
    assert_array_equal(dist(3.0, np.ones((50, 2))), 0.0)


def test_sample_disturbance_reproducible_and_seed_dependent():
    def draw(seed):
        d = sample_disturbance(np.random.default_rng(seed), RANGES, 200)
        t = np.linspace(0, 40, 41)[:, None]
        vel = np.linspace(-1, 1, 400).reshape(200, 2)
        return d, np.stack([d(ti, vel) for ti in t[:, 0]])

    before = _global_rng_state()
    (d1, F1), (d2, F2), (_, F3) = draw(5), draw(5), draw(6)
    assert np.array_equal(_global_rng_state(), before)  # the global RNG is untouched
    assert np.array_equal(F1, F2)
    for a, b in zip(d1.terms, d2.terms):
        for name in vars(a):
            assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert not np.allclose(F1, F3)


def test_time_only_terms_accept_time_grid():
    """Time-only parts evaluate many times at once: ``t`` of shape (n, B) -> (n, B, 2)."""
    B = 7
    dist = sample_disturbance(np.random.default_rng(4), DisturbanceRanges(n_sin=2), B)
    t = np.linspace(0, 30, 5)[:, None] + np.linspace(0, 1, B)  # (5, B)
    vel = np.zeros((B, 2))
    grid = dist(t, vel)
    assert grid.shape == (5, B, 2)
    for k in range(5):
        assert_allclose(grid[k], dist(t[k], vel), rtol=1e-14, atol=1e-14)


def test_sinusoid_and_bumps_formulas():
    rng = np.random.default_rng(8)
    amp, freq, phase = rng.uniform(0, 1, (3, 4, 2, 3))
    s = SinusoidDisturbance(amp, freq, phase)
    c, w = rng.uniform(0, 10, (4, 2, 3)), rng.uniform(0.2, 1, (4, 2, 3))
    g = GaussianBumps(amp, c, w)
    t = 2.7
    for b in range(4):
        for ch in range(2):
            want_s = sum(
                amp[b, ch, k] * np.sin(freq[b, ch, k] * t + phase[b, ch, k]) for k in range(3)
            )
            want_g = sum(
                amp[b, ch, k] * np.exp(-((t - c[b, ch, k]) ** 2) / (2 * w[b, ch, k] ** 2))
                for k in range(3)
            )
            assert_allclose(s(t, np.zeros((4, 2)))[b, ch], want_s, rtol=1e-14)
            assert_allclose(g(t, np.zeros((4, 2)))[b, ch], want_g, rtol=1e-14)


def test_coulomb_viscous_formula():
    rng = np.random.default_rng(9)
    c = rng.uniform(0, 2, (30, 2))
    b = rng.uniform(0, 1, (30, 2))
    vel = rng.uniform(-3, 3, (30, 2))
    f = CoulombViscous(c, b, v_eps=0.05)
    assert f.velocity_dependent
    assert_allclose(f(0.0, vel), c * np.tanh(vel / 0.05) + b * vel, rtol=1e-15)
    assert_allclose(f(5.0, -vel), -f(5.0, vel), rtol=1e-15)  # odd in the velocity
    assert_array_equal(f(1.0, np.zeros((30, 2))), 0.0)
    # far from rest the smooth sign is the Coulomb sign
    fast = np.full((30, 2), 2.0)
    assert_allclose(f(0.0, fast), c + b * 2.0, rtol=1e-12)
    # dissipative: F_bar enters as D z'' + F_bar = u, so it has the sign of the velocity
    assert np.all(f(0.0, vel) * vel >= 0)


def test_split_disturbance():
    B = 100
    dist = sample_disturbance(np.random.default_rng(10), RANGES, B)
    time_part, vel_part = split_disturbance(dist)
    assert isinstance(vel_part, CoulombViscous) and vel_part.velocity_dependent
    assert isinstance(time_part, SumDisturbance) and not time_part.velocity_dependent
    assert all(not t.velocity_dependent for t in time_part.terms)
    vel = np.random.default_rng(11).uniform(-2, 2, (B, 2))
    for t in [0.0, 7.3, 20.0]:
        assert_allclose(time_part(t, vel) + vel_part(t, vel), dist(t, vel), rtol=1e-14, atol=1e-14)
        # the time-only part ignores the velocity
        assert_array_equal(time_part(t, vel), time_part(t, np.zeros((B, 2))))
    # single terms
    paper = PaperDisturbance()
    assert split_disturbance(paper) == (paper, None)
    fric = CoulombViscous(np.ones((1, 2)), np.zeros((1, 2)))
    tp, vp = split_disturbance(fric)
    assert tp is None and vp is fric
    # a sum built with + splits the same way
    tp, vp = split_disturbance(paper + fric)
    assert tp is paper and vp is fric


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"constant": (1.0, 0.0)}, "constant"),
        ({"constant": (float("nan"), 1.0)}, "constant"),
        ({"constant": (1.0,)}, "constant"),
        ({"constant": 5.0}, "constant"),
        ({"sin_amp": (0.0, float("inf"))}, "sin_amp"),
        ({"sin_freq": (-1.0, 1.0)}, "sin_freq"),
        ({"bump_amp": (20.0, 5.0)}, "bump_amp"),
        ({"bump_time": (float("-inf"), 5.0)}, "bump_time"),
        ({"bump_width": (0.0, 1.0)}, "bump_width"),
        ({"bump_width": (-0.5, 1.0)}, "bump_width"),
        ({"coulomb": (0.5, 0.1)}, "coulomb"),
        ({"viscous": (0.0, float("nan"))}, "viscous"),
        ({"n_sin": -1}, "n_sin"),
        ({"n_sin": 1.5}, "n_sin"),
        ({"n_bumps": (2, 1)}, "n_bumps"),
        ({"n_bumps": (-1, 1)}, "n_bumps"),
        ({"v_eps": 0.0}, "v_eps"),
    ],
)
def test_disturbance_ranges_validation(kwargs, field):
    with pytest.raises(ValueError, match=rf"^{field}\b"):
        DisturbanceRanges(**kwargs)


def test_sample_disturbance_rejects_bad_batch():
    with pytest.raises(ValueError, match="batch"):
        sample_disturbance(np.random.default_rng(0), DisturbanceRanges(), 0)

"""The followers' recovery mode (baselines.reference.RecoveryConfig)."""

from __future__ import annotations

import numpy as np
import pytest

from baselines.classical import ClassicalConfig, kanayama
from baselines.mpc import MPCConfig, rigid_follower_velocity
from baselines.reference import RecoveryConfig, ReferenceController
from wmrf_env.formation import formation_to_pose
from wmrf_env.params import RobotParams
from wmrf_env.trajectories import ReferenceSample

SLOTS = np.array([[1.0, np.pi / 2, 0.0], [1.0, -np.pi / 2, 0.0]])
D = RobotParams().d


def _plan(ctrl, X, leader=(0.0, 0.0, 0.0), vel=(2.0, 0.2)):
    """One plan with the followers placed at formation states ``X`` (n, 3)."""
    lp = np.array([leader], dtype=float)
    fp = formation_to_pose(lp[:, None], np.asarray(X, dtype=float)[None], D)
    ref = ReferenceSample(pose=lp[0].copy(), vel=np.array(vel), acc=np.zeros(2))
    _, cmds = ctrl.plan(lp, np.array([vel]), fp, ref)
    return cmds[0], fp[0]


def test_followers_near_their_slots_keep_the_mpc_bit_for_bit():
    near = SLOTS + [[0.1, 0.2, 0.1], [-0.2, -0.4, 0.0]]
    a = ReferenceController(SLOTS, batch=1)
    b = ReferenceController(SLOTS, batch=1, recovery=RecoveryConfig())
    for _ in range(3):
        ca, _ = _plan(a, near)
        cb, _ = _plan(b, near)
        np.testing.assert_array_equal(ca, cb)
    assert not b.recovering.any()


def test_a_far_follower_gets_kanayamas_command_and_its_mpc_starts_from_it():
    rc = RecoveryConfig(psi_dev=0.5, rho_dev=0.3, k1=1.5)
    ctrl = ReferenceController(SLOTS, batch=1, recovery=rc)
    far = SLOTS.copy()
    far[0, 1] = np.pi / 2 + 0.8  # 0.8 rad behind its slot
    cmds, fp = _plan(ctrl, far)
    assert ctrl.recovering.tolist() == [[True, False]]
    lp = np.zeros((1, 3))
    want = formation_to_pose(lp[:, None], SLOTS[None], D)[0, 0]
    vel = rigid_follower_velocity(SLOTS[0], np.array([2.0, 0.2]))
    expect = kanayama(fp[0], want, vel, ClassicalConfig(k1=1.5, k2=1.0, k3=2.0))
    lo, hi = MPCConfig().u_bounds
    np.testing.assert_allclose(cmds[0], np.clip(expect, lo, hi), rtol=0, atol=1e-12)
    # the MPC's rate bounds (15) start from the issued command at the next period
    np.testing.assert_array_equal(ctrl.follower_mpc._u_prev[0], cmds[0])
    again, _ = _plan(ctrl, SLOTS)  # back in its slot: the MPC again, one rate step away
    assert not ctrl.recovering.any()
    assert np.all(np.abs(again[0] - cmds[0]) <= MPCConfig().du_max + 1e-9)


def test_the_angle_test_wraps():
    ctrl = ReferenceController(SLOTS, batch=1, recovery=RecoveryConfig(psi_dev=0.5))
    X = SLOTS.copy()
    X[1, 1] = -np.pi / 2 + 2 * np.pi + 0.1  # the same bearing, written 2 pi higher
    _plan(ctrl, X)
    assert not ctrl.recovering.any()


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"psi_dev": 0.0}, "psi_dev"),
        ({"psi_dev": 4.0}, "psi_dev"),
        ({"rho_dev": -1.0}, "rho_dev"),
        ({"k2": -1.0}, "k2"),
    ],
)
def test_bad_recovery_settings_name_the_parameter(kw, match):
    with pytest.raises(ValueError, match=match):
        RecoveryConfig(**kw)


def test_recovery_must_be_a_config():
    with pytest.raises(TypeError, match="recovery must be a RecoveryConfig"):
        ReferenceController(SLOTS, recovery={"psi_dev": 0.5})

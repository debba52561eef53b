"""Adaptive terminal sliding-mode controller (ATSMC) of the leader's dynamics, eqs. (24)-(27).

For the plant ``D z'' + F_bar = u`` (22), ``z = [x_v, theta]``, error ``e = z - z^d``::

    s  = e' + N E,     E' = sig^gamma(e)                               (24)
    u  = -K_w s - K_v sgn(s) + D z''_d - D N E' + F_hat                (26)
    F_hat' = -mu s                                                     (27)

All gains are diagonal and stored as 2-vectors. Batched: states carry a leading batch axis.
Options beyond the paper (all off in the paper scenario): a boundary layer (``sgn(s)`` ->
``sat(s / phi)``), adaptation off ("without compensation", ``F_hat = 0``), actuator limits
``|u_i| <= u_max_i``, and anti-windup of (27) by projection of ``F_hat`` onto a box or by
conditional integration (freeze a channel's estimate while its actuator saturates).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, NamedTuple, get_args

import numpy as np

from wmrf_env._validation import as_vector, check_nonnegative, check_positive


def sig(x: np.ndarray, alpha) -> np.ndarray:
    """``sig^alpha(x) = sgn(x) |x|^alpha`` (Lemma 3.2).

    ``|x|^(1/2)`` is taken as ``sqrt(|x|)``, correctly rounded (a libm ``pow`` may differ
    from it by one unit in the last place, depending on the machine), as the compiled
    kernel does.
    """
    mag = np.abs(x)
    if np.ndim(alpha) == 0 and alpha == 0.5:
        return np.sign(x) * np.sqrt(mag)
    return np.sign(x) * np.where(np.equal(alpha, 0.5), np.sqrt(mag), mag**alpha)


AntiWindup = Literal["none", "projection", "conditional"]
ANTI_WINDUP: tuple[str, ...] = get_args(AntiWindup)


@dataclass(frozen=True)
class ATSMCConfig:
    """Gains of Section 4 by default; options documented in the module docstring."""

    gamma: tuple[float, float] = (0.5, 0.5)
    N: tuple[float, float] = (0.01, 0.01)
    K_w: tuple[float, float] = (20.0, 5.0)
    K_v: tuple[float, float] = (40.0, 20.0)
    mu: tuple[float, float] = (300.0, 300.0)
    boundary_layer: float = 0.0  # phi; 0 means the pure sgn of (26)
    adaptation: bool = True  # False: "without compensation", F_hat = 0
    u_max: tuple[float, float] | None = None  # N, actuator limits on [u1, u2]; None = none
    anti_windup: AntiWindup = "none"  # "none" | "projection" | "conditional"
    F_hat_max: tuple[float, float] = (50.0, 50.0)  # N, projection box |F_hat_i| <= F_hat_max_i
    dt: float = 1e-3  # s, inner control/integration step

    def __post_init__(self) -> None:
        g = as_vector("gamma", self.gamma, 2)
        if np.any(g <= 0) or np.any(g >= 1):
            raise ValueError(f"gamma must be in (0, 1) per channel, got {self.gamma!r}")
        for name in ("N", "K_w", "K_v", "mu"):
            v = as_vector(name, getattr(self, name), 2)
            if name == "mu" or name == "N":
                if np.any(v <= 0):
                    raise ValueError(f"{name} must be > 0 per channel, got {getattr(self, name)!r}")
            elif np.any(v < 0):
                raise ValueError(f"{name} must be >= 0 per channel, got {getattr(self, name)!r}")
            object.__setattr__(self, name, tuple(map(float, v)))
        object.__setattr__(self, "gamma", tuple(map(float, g)))
        check_nonnegative("boundary_layer", self.boundary_layer)
        if self.u_max is not None:
            um = as_vector("u_max", self.u_max, 2)
            if np.any(um <= 0):
                raise ValueError(f"u_max must be > 0 per channel, got {self.u_max!r}")
            object.__setattr__(self, "u_max", tuple(map(float, um)))
        if self.anti_windup not in ANTI_WINDUP:
            raise ValueError(f"anti_windup must be one of {ANTI_WINDUP}, got {self.anti_windup!r}")
        fm = as_vector("F_hat_max", self.F_hat_max, 2)
        if np.any(fm <= 0):
            raise ValueError(f"F_hat_max must be > 0 per channel, got {self.F_hat_max!r}")
        object.__setattr__(self, "F_hat_max", tuple(map(float, fm)))
        check_positive("dt", self.dt)


class ATSMCState(NamedTuple):
    E: np.ndarray  # (..., 2) integral of sig^gamma(e)
    F_hat: np.ndarray  # (..., 2) N, disturbance estimate


class ATSMCOutput(NamedTuple):
    u: np.ndarray  # (..., 2) N, command after the actuator limit
    u_raw: np.ndarray  # (..., 2) N, eq. (26) before the limit
    s: np.ndarray  # (..., 2) sliding variable
    saturated: np.ndarray  # (..., 2) bool


class ATSMC:
    """Eqs. (24)-(27) with an explicit-Euler update of ``E`` and ``F_hat`` at step ``dt``.

    ``inertia_diag`` is the controller's model of ``D = diag(m, (J - m d^2)/R)``.
    """

    def __init__(self, inertia_diag: np.ndarray, config: ATSMCConfig | None = None) -> None:
        self.config = cfg = config or ATSMCConfig()
        self.D = as_vector("inertia_diag", inertia_diag, 2)
        if np.any(self.D <= 0):
            raise ValueError(f"inertia_diag must be > 0, got {self.D.tolist()!r}")
        self.gamma = np.asarray(cfg.gamma)
        self.N = np.asarray(cfg.N)
        self.K_w = np.asarray(cfg.K_w)
        self.K_v = np.asarray(cfg.K_v)
        self.mu = np.asarray(cfg.mu)
        self.u_max = None if cfg.u_max is None else np.asarray(cfg.u_max)
        self.F_hat_max = np.asarray(cfg.F_hat_max)
        self.DN = self.D * self.N  # D N of eq. (26)
        #: the gains as the compiled kernel reads them, (8, 2): gamma, N, K_w, K_v, D, D N,
        #: F_hat_max, mu
        self.kernel_gains = np.array(
            [self.gamma, self.N, self.K_w, self.K_v, self.D, self.DN, self.F_hat_max, self.mu],
            dtype=float,
        )

    def initial_state(self, batch_shape: tuple[int, ...] = ()) -> ATSMCState:
        """``E(0) = 0`` and ``F_hat(0) = 0`` (the paper scenario's convention)."""
        return ATSMCState(np.zeros(batch_shape + (2,)), np.zeros(batch_shape + (2,)))

    def switching(self, s: np.ndarray) -> np.ndarray:
        phi = self.config.boundary_layer
        if phi > 0.0:
            return np.clip(s / phi, -1.0, 1.0)
        return np.sign(s)

    def control(
        self, state: ATSMCState, e: np.ndarray, e_dot: np.ndarray, zdd_d: np.ndarray
    ) -> tuple[ATSMCOutput, ATSMCState]:
        """One inner step: the command (26) and the updated ``(E, F_hat)`` after ``dt``."""
        cfg = self.config
        E_dot = sig(e, self.gamma)  # eq. (24)
        s = e_dot + self.N * state.E
        u_raw = (
            -self.K_w * s
            - self.K_v * self.switching(s)
            + self.D * zdd_d
            - self.DN * E_dot
            + state.F_hat
        )  # eq. (26)
        if self.u_max is not None:
            u = np.clip(u_raw, -self.u_max, self.u_max)
            saturated = u != u_raw
        else:
            u = u_raw
            saturated = np.zeros(u.shape, dtype=bool)
        E_new = state.E + cfg.dt * E_dot
        if cfg.adaptation:
            dF = -cfg.dt * self.mu * s  # eq. (27)
            if cfg.anti_windup == "conditional":
                dF = np.where(saturated, 0.0, dF)
            F_new = state.F_hat + dF
            if cfg.anti_windup == "projection":
                F_new = np.clip(F_new, -self.F_hat_max, self.F_hat_max)
        else:
            F_new = state.F_hat
        return ATSMCOutput(u, u_raw, s, saturated), ATSMCState(E_new, F_new)

"""Low-level speed and yaw-rate controllers: adaptive RBF-NN (eqs. (3)-(4)) and plain PID.

Both take the guidance commands (u_d, r_d) and the measured body velocities nu and
return the commanded inputs (tau_u, tau_r) *before* saturation, plus their new state.
Both see only the nominal model (``CyberShip2`` coefficients) and nu: never the true
disturbance nor the model bias.

Reference filter (a choice the letter leaves open): eq. (3) needs u_d_dot and r_d_dot,
which a guidance law does not provide. Each command passes through a first-order
filter x_f_dot = (x_d - x_f) / T_f (exact discretisation); the controller tracks x_f
and uses the filter's own derivative (x_d - x_f) / T_f as feed-forward. T_f = 0 turns
the filter off (the raw command is tracked with zero feed-forward).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import NamedTuple

import torch
from torch import Tensor

from usv_marl.vessel import CyberShip2, VesselState


def reference_filter(x_f: Tensor, x_d: Tensor, T: float, dt: float) -> tuple[Tensor, Tensor]:
    """One step of x_f_dot = (x_d - x_f)/T (exact discretisation); returns (x_f_new, x_f_dot)."""
    if T <= 0.0:
        return x_d, torch.zeros_like(x_d)
    x_new = x_f + (1.0 - math.exp(-dt / T)) * (x_d - x_f)
    return x_new, (x_d - x_new) / T


class RBFState(NamedTuple):
    """Per-vehicle state of the adaptive controller."""

    W1: Tensor  # (m, *batch) surge weights of eq. (4), node axis first (see ``regressor``)
    W3: Tensor  # (m, *batch) yaw weights of eq. (4)
    beta1: Tensor  # saturation-compensation state, surge
    beta3: Tensor  # saturation-compensation state, yaw
    u_f: Tensor  # filtered surge-speed command
    r_f: Tensor  # filtered yaw-rate command


@dataclass
class RBFController:
    """Adaptive RBF neural-network controller of eqs. (3)-(4) with saturation compensation.

        tau_u = m11* (K1 u_e + W1^T S(Z) + u_d_dot + mu_u beta1)
        tau_r = m_r  (K3 r_e + W3^T S(Z) + r_d_dot + mu_r beta3) / m22*
        W1_dot = Gamma1 (S(Z) u_e - kappa1 W1),   W3_dot = Gamma3 (S(Z) r_e - kappa3 W3)
        beta1_dot = -alpha1 beta1 + (delta1(tau_u) - tau_u) / m11*
        beta3_dot = -alpha3 beta3 + m22* (delta3(tau_r) - tau_r) / m_r

    u_e = u_d - u and r_e = r_d - r. With ``adaptation_error="compensated"`` (default) eq. (4)
    is driven by z = e + beta instead of e: since beta integrates the actuator deficit, the
    deficit cancels in z_dot and the weights do not wind up while the input saturates
    (``"tracking"`` is eq. (4) as printed; it winds up, see tests/test_controller.py).
    S(Z) has ``nodes`` Gaussian nodes on Z = [u, v, r],
    S_i = exp(-|Z - c_i|^2 / (2 b^2)), centres c_i spread evenly on the diagonal of the
    operating box ``[u_range] x [v_range] x [r_range]``. Gamma = gamma I. Weights and beta
    are integrated with explicit Euler at the control period.
    """

    vessel: CyberShip2
    tau_u_max: float
    tau_r_max: float
    nodes: int
    gamma1: float
    gamma3: float
    kappa1: float
    kappa3: float
    K1: float
    K3: float
    alpha1: float
    alpha3: float
    mu_u: float
    mu_r: float
    width: float
    u_range: tuple[float, float]
    v_range: tuple[float, float]
    r_range: tuple[float, float]
    filter_T_u: float
    filter_T_r: float
    adapt: bool
    adaptation_error: str

    def __post_init__(self) -> None:
        lin = lambda lo_hi: torch.linspace(lo_hi[0], lo_hi[1], self.nodes, dtype=torch.float64)
        # (3, m)
        self._centres64 = torch.stack([lin(self.u_range), lin(self.v_range), lin(self.r_range)])
        self._cache: dict = {}

    def _centres(self, like: Tensor) -> Tensor:
        key = (like.device, like.dtype)
        if key not in self._cache:
            self._cache[key] = self._centres64.to(device=like.device, dtype=like.dtype)
        return self._cache[key]

    def regressor(self, u: Tensor, v: Tensor, r: Tensor) -> Tensor:
        """S(Z) for Z = [u, v, r]: shape (nodes, *batch).

        The node axis comes first so that the batch is the contiguous inner axis: every
        element-wise kernel then vectorises over vessels.
        """
        c = self._centres(u).reshape(3, self.nodes, *([1] * u.dim()))
        du = u - c[0]
        dv = v - c[1]
        dr = r - c[2]
        return torch.exp((du * du + dv * dv + dr * dr) * (-0.5 / (self.width * self.width)))

    def init_state(self, batch_shape, device=None, dtype=torch.float32) -> RBFState:
        z = torch.zeros(batch_shape, device=device, dtype=dtype)
        self._centres(z)  # fill the cache here: a miss inside a compiled step costs a recompile
        w = torch.zeros((self.nodes, *z.shape), device=device, dtype=dtype)
        return RBFState(w, w.clone(), z, z.clone(), z.clone(), z.clone())

    @staticmethod
    def reset_state(state: RBFState, mask: Tensor, fresh: RBFState) -> RBFState:
        return RBFState(*(torch.where(mask, f, s) for s, f in zip(state, fresh)))

    def step(self, st: RBFState, nu: VesselState, u_d: Tensor, r_d: Tensor, dt: float):
        """One control period: returns (tau_u, tau_r) before saturation and the next state."""
        p = self.vessel
        u_f, u_f_dot = reference_filter(st.u_f, u_d, self.filter_T_u, dt)
        r_f, r_f_dot = reference_filter(st.r_f, r_d, self.filter_T_r, dt)
        u_e = u_f - nu.u
        r_e = r_f - nu.r
        S = self.regressor(nu.u, nu.v, nu.r)
        tau_u = p.m11 * (self.K1 * u_e + (st.W1 * S).sum(0) + u_f_dot + self.mu_u * st.beta1)
        tau_r = (
            p.m_r * (self.K3 * r_e + (st.W3 * S).sum(0) + r_f_dot + self.mu_r * st.beta3) / p.m22
        )
        # Saturation-compensation states driven by the actuator deficit delta(tau) - tau.
        du = tau_u.clamp(-self.tau_u_max, self.tau_u_max) - tau_u
        dr = tau_r.clamp(-self.tau_r_max, self.tau_r_max) - tau_r
        beta1 = st.beta1 + dt * (-self.alpha1 * st.beta1 + du / p.m11)
        beta3 = st.beta3 + dt * (-self.alpha3 * st.beta3 + p.m22 * dr / p.m_r)
        if self.adapt:
            if self.adaptation_error == "compensated":  # z = e + beta: the deficit cancels in z_dot
                z_u, z_r = u_e + st.beta1, r_e + st.beta3
            else:  # "tracking": eq. (4) as printed
                z_u, z_r = u_e, r_e
            W1 = st.W1 + (dt * self.gamma1) * (S * z_u - self.kappa1 * st.W1)
            W3 = st.W3 + (dt * self.gamma3) * (S * z_r - self.kappa3 * st.W3)
        else:
            W1, W3 = st.W1, st.W3
        return tau_u, tau_r, RBFState(W1, W3, beta1, beta3, u_f, r_f)

    @staticmethod
    def weight_norms(st: RBFState) -> tuple[Tensor, Tensor]:
        return st.W1.norm(dim=0), st.W3.norm(dim=0)


class PIDState(NamedTuple):
    i_u: Tensor
    i_r: Tensor
    e_u: Tensor  # previous errors, for the derivative term
    e_r: Tensor
    u_f: Tensor
    r_f: Tensor


@dataclass
class PIDController:
    """Plain PID on u_e and r_e (the comparison of the letter's ref. [5]).

    No model knowledge. Anti-windup by conditional integration: the integrator freezes
    while the commanded input is saturated in the direction of the error.
    """

    vessel: CyberShip2
    tau_u_max: float
    tau_r_max: float
    kp_u: float
    ki_u: float
    kd_u: float
    kp_r: float
    ki_r: float
    kd_r: float
    filter_T_u: float
    filter_T_r: float

    def init_state(self, batch_shape, device=None, dtype=torch.float32) -> PIDState:
        z = torch.zeros(batch_shape, device=device, dtype=dtype)
        return PIDState(*(z.clone() for _ in range(6)))

    @staticmethod
    def reset_state(state: PIDState, mask: Tensor, fresh: PIDState) -> PIDState:
        return PIDState(*(torch.where(mask, f, s) for s, f in zip(state, fresh)))

    def step(self, st: PIDState, nu: VesselState, u_d: Tensor, r_d: Tensor, dt: float):
        u_f, _ = reference_filter(st.u_f, u_d, self.filter_T_u, dt)
        r_f, _ = reference_filter(st.r_f, r_d, self.filter_T_r, dt)
        e_u = u_f - nu.u
        e_r = r_f - nu.r
        tau_u = self.kp_u * e_u + self.ki_u * st.i_u + self.kd_u * (e_u - st.e_u) / dt
        tau_r = self.kp_r * e_r + self.ki_r * st.i_r + self.kd_r * (e_r - st.e_r) / dt
        sat_u = (tau_u.abs() >= self.tau_u_max) & (tau_u * e_u > 0)
        sat_r = (tau_r.abs() >= self.tau_r_max) & (tau_r * e_r > 0)
        i_u = torch.where(sat_u, st.i_u, st.i_u + dt * e_u)
        i_r = torch.where(sat_r, st.i_r, st.i_r + dt * e_r)
        return tau_u, tau_r, PIDState(i_u, i_r, e_u, e_r, u_f, r_f)


CONTROLLERS = {"rbf": RBFController, "pid": PIDController}


def make_controller(
    cfg, vessel: CyberShip2, tau_u_max: float, tau_r_max: float
) -> RBFController | PIDController:
    """Build the controller named by ``cfg.name`` from a ``ControllerConfig``: every field of
    its dataclass from the config key of the same name (``ControllerConfig`` and
    conf/controller/NAME.yaml hold the values), the vessel and its actuator limits."""
    cls = CONTROLLERS.get(cfg.name)
    if cls is None:
        raise ValueError(f"unknown controller {cfg.name!r} (known: {', '.join(CONTROLLERS)})")
    given = {"vessel": vessel, "tau_u_max": tau_u_max, "tau_r_max": tau_r_max}
    params = {
        f.name: given[f.name] if f.name in given else _plain(getattr(cfg, f.name))
        for f in fields(cls)
        if f.init
    }
    return cls(**params)


def _plain(v):
    """Config lists (the RBF centres' ranges) as tuples, everything else as it is."""
    return tuple(v) if isinstance(v, Sequence) and not isinstance(v, str) else v

"""CyberShip II 3-DOF manoeuvring model, eq. (1) of the letter.

    eta_dot = J(psi) nu
    M nu_dot + C(nu) nu + D(nu) nu = delta(tau) + d

with eta = [x, y, psi] (NED: x north, y east, psi clockwise from north), nu = [u, v, r]
in the body frame, tau = [tau_u, 0, tau_r] and delta(.) the hard input saturation.
Parameters are Skjetne, Smogeli and Fossen (2004); docs/model.md, "Vessel", says how they
enter M, C(nu) and D(nu).

Everything here works on *structure-of-arrays* tensors: each state component is a
tensor of the same (arbitrary) batch shape, on any device, in float32 or float64.
That keeps the hot loop at a few dozen element-wise kernels, which is what makes a
batch of 65536 vessels cheap (and lets ``torch.compile`` fuse it into one loop).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Protocol

import torch
from torch import Tensor

# Main dimensions of CyberShip II (Skjetne, Smogeli and Fossen 2004), m: drawn, never simulated
LENGTH = 1.255
BEAM = 0.29


@dataclass
class CyberShip2:
    """Rigid-body, added-mass and damping coefficients of CyberShip II (SI units)."""

    m: float = 23.8
    I_z: float = 1.76
    x_g: float = 0.046
    X_udot: float = -2.0
    Y_vdot: float = -10.0
    Y_rdot: float = 0.0
    N_vdot: float = 0.0
    N_rdot: float = -1.0
    # Damping: linear and nonlinear (|.|-weighted) hydrodynamic derivatives.
    X_u: float = -0.72253
    X_uu: float = -1.32742
    X_uuu: float = -5.86643
    Y_v: float = -0.88965
    Y_vv: float = -36.47287
    Y_rv: float = -0.805
    Y_r: float = -7.250
    Y_vr: float = -0.845
    Y_rr: float = -3.450
    N_v: float = 0.03130
    N_vv: float = 3.95645
    N_rv: float = 0.130
    N_r: float = -1.900
    N_vr: float = 0.080
    N_rr: float = -0.750

    # --- inertia matrix M = M_RB + M_A --------------------------------------------
    @property
    def m11(self) -> float:
        return self.m - self.X_udot

    @property
    def m22(self) -> float:
        return self.m - self.Y_vdot

    @property
    def m23(self) -> float:
        return self.m * self.x_g - self.Y_rdot

    @property
    def m32(self) -> float:
        return self.m * self.x_g - self.N_vdot

    @property
    def m33(self) -> float:
        return self.I_z - self.N_rdot

    @property
    def m_r(self) -> float:
        """Determinant of the sway-yaw block, m22*m33 - m23*m32 (eq. (2))."""
        return self.m22 * self.m33 - self.m23 * self.m32

    def d11(self, u: Tensor) -> Tensor:
        """Surge damping d11(u) = -X_u - X_|u|u |u| - X_uuu u^2."""
        return -self.X_u - self.X_uu * u.abs() - self.X_uuu * u * u

    def steady_surge_speed(self, thrust: float) -> float:
        """Solve d11(u) u = T for u (bisection), the steady surge speed under thrust T."""
        lo, hi = (0.0, 10.0) if thrust >= 0 else (-10.0, 0.0)
        f = lambda u: (-self.X_u - self.X_uu * abs(u) - self.X_uuu * u * u) * u - thrust
        for _ in range(200):
            mid = 0.5 * (lo + hi)
            if (f(mid) > 0) == (f(hi) > 0):
                hi = mid
            else:
                lo = mid
        return 0.5 * (lo + hi)


class VesselState(NamedTuple):
    """Pose eta = (x, y, psi) in NED and body velocities nu = (u, v, r)."""

    x: Tensor
    y: Tensor
    psi: Tensor
    u: Tensor
    v: Tensor
    r: Tensor

    @staticmethod
    def zeros(batch_shape, device=None, dtype=torch.float32) -> VesselState:
        z = torch.zeros(batch_shape, device=device, dtype=dtype)
        return VesselState(z, z.clone(), z.clone(), z.clone(), z.clone(), z.clone())

    def where(self, mask: Tensor, other: VesselState) -> VesselState:
        """Component-wise ``torch.where(mask, other, self)``."""
        return VesselState(*(torch.where(mask, o, s) for s, o in zip(self, other)))


class BodyForce(NamedTuple):
    """Generalised forces in the body frame: [X, Y, N] (N, N, N m)."""

    X: Tensor
    Y: Tensor
    N: Tensor


class ExternalForce(Protocol):
    """The disturbance d of eq. (1) plus model bias, split for speed into a part that
    depends only on time (``earth``, evaluated once per RK stage time) and a part that
    depends on the state (``body``, which receives cos(psi), sin(psi) already computed)."""

    def earth(self, t: Tensor) -> tuple[Tensor, Tensor] | None: ...

    def body(self, s: VesselState, c: Tensor, sn: Tensor, w) -> BodyForce: ...


def saturate(tau: Tensor, limit: float) -> Tensor:
    """Hard input saturation delta(tau) = sat(tau, +-limit) of eq. (1)."""
    return tau.clamp(-limit, limit)


def rigid_body_rates(
    p: CyberShip2,
    s: VesselState,
    tau_u: Tensor,
    tau_r: Tensor,
    ext: ExternalForce | None = None,
    w=None,
) -> VesselState:
    """Right-hand side of eq. (1): (eta_dot, nu_dot) for applied (already saturated) tau.

    ``ext.body(s, cos psi, sin psi, w)`` adds the external force, ``w = ext.earth(t)``.
    """
    u, v, r = s.u, s.v, s.r
    c, sn = torch.cos(s.psi), torch.sin(s.psi)
    au, av, ar = u.abs(), v.abs(), r.abs()
    # D(nu) entries (docs/model.md, "Vessel").
    d11 = -p.X_u - p.X_uu * au - p.X_uuu * u * u
    d22 = -p.Y_v - p.Y_vv * av - p.Y_rv * ar
    d23 = -p.Y_r - p.Y_vr * av - p.Y_rr * ar
    d32 = -p.N_v - p.N_vv * av - p.N_rv * ar
    d33 = -p.N_r - p.N_vr * av - p.N_rr * ar
    # C(nu) nu with c13 = -(m22 v + m23 r), c23 = m11 u, c31 = -c13, c32 = -c23.
    k = p.m22 * v + p.m23 * r
    F1 = tau_u + k * r - d11 * u
    F2 = -p.m11 * u * r - d22 * v - d23 * r
    F3 = tau_r - k * u + p.m11 * u * v - d32 * v - d33 * r
    if ext is not None:
        f = ext.body(s, c, sn, w)
        F1 = F1 + f.X
        F2 = F2 + f.Y
        F3 = F3 + f.N
    # Invert M: surge decoupled, sway-yaw 2x2 block with determinant m_r.
    u_dot = F1 / p.m11
    v_dot = (p.m33 * F2 - p.m23 * F3) / p.m_r
    r_dot = (p.m22 * F3 - p.m32 * F2) / p.m_r
    return VesselState(u * c - v * sn, u * sn + v * c, r, u_dot, v_dot, r_dot)


def _axpy(s: VesselState, h: float, k: VesselState) -> VesselState:
    return VesselState(*(a + h * b for a, b in zip(s, k)))


def integrate(
    p: CyberShip2,
    s: VesselState,
    t: Tensor | float,
    dt: float,
    tau_u: Tensor,
    tau_r: Tensor,
    external: ExternalForce | None = None,
    substeps: int = 1,
    method: str = "rk4",
) -> VesselState:
    """Advance eq. (1) over one control period dt with tau held constant (zero-order hold).

    ``method`` is "rk4" (classical fourth-order Runge-Kutta) or "euler"; the period is split
    into ``substeps`` equal steps. The external force is evaluated at every stage, so a
    time-varying omega(t) is integrated at the order of the method.
    """
    h = dt / substeps
    ext = external
    earth = (ext.earth) if ext is not None else (lambda tt: None)
    f = lambda ss, w: rigid_body_rates(p, ss, tau_u, tau_r, ext, w)
    for i in range(substeps):
        t0 = t + i * h
        if method == "rk4":
            w_mid = earth(t0 + 0.5 * h)
            k1 = f(s, earth(t0))
            k2 = f(_axpy(s, 0.5 * h, k1), w_mid)
            k3 = f(_axpy(s, 0.5 * h, k2), w_mid)
            k4 = f(_axpy(s, h, k3), earth(t0 + h))
            s = VesselState(
                *(
                    a + (h / 6.0) * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                    for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4)
                )
            )
        elif method == "euler":
            s = _axpy(s, h, f(s, earth(t0)))
        else:
            raise ValueError(f"unknown integration method {method!r} (known: rk4, euler)")
    return s


def kinetic_energy(p: CyberShip2, s: VesselState) -> Tensor:
    """T = 1/2 nu^T M nu (M symmetric here since m23 = m32 for CyberShip II)."""
    u, v, r = s.u, s.v, s.r
    return 0.5 * (p.m11 * u * u + p.m22 * v * v + (p.m23 + p.m32) * v * r + p.m33 * r * r)


def wrap_angle(a: Tensor) -> Tensor:
    """Wrap an angle to [-pi, pi)."""
    return torch.remainder(a + math.pi, 2.0 * math.pi) - math.pi

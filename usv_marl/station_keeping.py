"""Station keeping of a waiting follower: a disturbance observer and a hold law.

On a survey a follower whose slot jumps back at a leader's switch waits at u_d ~ 0 until the
slot comes by (docs/formation.md). At rest an underactuated vessel has no sway force of its
own, so the current pushes it sideways off its path: the CyberShip II drifts at
d22(v) v = |F_y|, about 0.27 m/s under 3 N, metres in a 20 s wait, and it must then steer
back before its bearing is within 2 deg. The only attitude in which it can hold still is with
its bow (or stern) axis along the disturbance force F: then F has no sway component and the
surge loop, holding u = 0, balances it with tau_u (forward thrust with the bow against F,
reverse thrust with the stern against it). docs/model.md, "Station keeping while a follower
waits", has the law and its values.

* ``force_residual``: the force the nominal eq. (1) leaves unexplained over one control period,
  d = M ((nu_1 - nu_0) / dt - nu_dot_nominal(nu_0, tau)), surge and sway
  (X = m11 a_u, Y = m22 a_v + m23 a_r), in NED. It contains omega(t), the model uncertainty
  Delta and the one-step integration error; the controller never sees omega itself.
* ``observe_force``: F_hat low-passed with time constant T_f.
* ``hold_commands``: the hold heading psi_h (the axis of F_hat, the bow against it where that
  is within 90 deg of the leg's course gamma_p, else the stern; gamma_p when
  |F_hat| < min_force) and the surge along the bow that closes the cross-track error,
  u_sk = sat(-k_y y_e sin(psi - gamma_p), +-u_max) (dy_e/dt = u sin(psi - gamma_p) + ...).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

from usv_marl.vessel import CyberShip2, VesselState, rigid_body_rates, wrap_angle


class StationKeeping(NamedTuple):
    """Values of ``scenario.follower_station_keeping`` (conf/scenario/survey.yaml)."""

    speed: float  # U_w, m/s: the waiting weight is 1 at rest and 0 above U_w
    time_constant: float  # T_f, s: the observer's low-pass
    min_force: float  # N: below it, no hold heading (the leg's course)
    cross_track_gain: float  # k_y, 1/s
    max_surge: float  # m/s: |u_sk| bound


def force_residual(
    p: CyberShip2, s0: VesselState, s1: VesselState, tau_u: Tensor, tau_r: Tensor, dt: float
) -> Tensor:
    """(..., 2) the NED force (north, east), N, that the nominal eq. (1) without external forces
    leaves unexplained from s0 to s1 one period dt later under the applied (tau_u, tau_r)."""
    nom = rigid_body_rates(p, s0, tau_u, tau_r)  # (eta_dot, nu_dot): nu_dot in (u, v, r)
    a_u = (s1.u - s0.u) / dt - nom.u
    a_v = (s1.v - s0.v) / dt - nom.v
    a_r = (s1.r - s0.r) / dt - nom.r
    X = p.m11 * a_u
    Y = p.m22 * a_v + p.m23 * a_r
    c, sn = torch.cos(s0.psi), torch.sin(s0.psi)
    return torch.stack((c * X - sn * Y, sn * X + c * Y), dim=-1)  # J(psi) [X, Y]


def observe_force(f_hat: Tensor, residual: Tensor, dt: float, time_constant: float) -> Tensor:
    """One step of the first-order low-pass F_hat <- F_hat + dt / T_f (d - F_hat)."""
    return f_hat + (dt / time_constant) * (residual - f_hat)


def hold_heading(f_hat: Tensor, gamma_p: Tensor, min_force: float) -> Tensor:
    """psi_h: the axis of F_hat with the bow against it if that lies within 90 deg of the leg's
    course gamma_p, else the stern against it; gamma_p where |F_hat| < min_force."""
    f_n, f_e = f_hat[..., 0], f_hat[..., 1]
    along = torch.atan2(f_e, f_n)  # the direction F pushes
    bow = along + math.pi
    psi_h = torch.where(torch.cos(bow - gamma_p) >= 0.0, bow, along)
    return torch.where(f_n * f_n + f_e * f_e < min_force * min_force, gamma_p, psi_h)


def waiting_weight(u_d: Tensor, u: Tensor, sk: StationKeeping) -> Tensor:
    """b = (1 - clamp(u_d / U_w, 0, 1)) (1 - clamp((u - u_max) / (U_w - u_max), 0, 1)), u_max the
    bound on u_sk: 1 for a vessel commanded to stay and no faster than its own hold surge, 0
    once its command or its surge speed reaches U_w (so a follower that eq. (5) slows for a
    moment at full speed is not turned)."""
    slow = ((u - sk.max_surge) / (sk.speed - sk.max_surge)).clamp(0.0, 1.0)
    return (1.0 - (u_d / sk.speed).clamp(0.0, 1.0)) * (1.0 - slow)


def hold_commands(
    sk: StationKeeping,
    f_hat: Tensor,
    st: VesselState,
    y_e: Tensor,
    gamma_p: Tensor,
    k_psi: float,
    r_max: float,
) -> tuple[Tensor, Tensor]:
    """(r_sk, u_sk): the heading-rate command toward psi_h, sat(k_psi wrap(psi_h - psi), r_max),
    and the surge along the bow that closes y_e."""
    psi_h = hold_heading(f_hat, gamma_p, sk.min_force)
    r_sk = (k_psi * wrap_angle(psi_h - st.psi)).clamp(-r_max, r_max)
    u_sk = (-sk.cross_track_gain * y_e * torch.sin(st.psi - gamma_p)).clamp(
        -sk.max_surge, sk.max_surge
    )
    return r_sk, u_sk

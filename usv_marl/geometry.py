"""Path and formation geometry of the letter's Fig. 2, in NED (x north, y east).

Straight path p_k -> p_k+1 with angle gamma_p = atan2(y_k+1 - y_k, x_k+1 - x_k).
The along- and cross-track errors are measured from the *end point* p_k+1:

    x_e =  (x - x_k+1) cos gamma_p + (y - y_k+1) sin gamma_p     (< 0 before the end)
    y_e = -(x - x_k+1) sin gamma_p + (y - y_k+1) cos gamma_p     (> 0 to starboard)
    psi_e = wrap(gamma_p - psi)

Formation (docs/model.md, "Geometry"): alpha_p = atan2(y_F - y_L, x_F - x_L),
alpha_pd = alpha_d + gamma_p, alpha_e = alpha_pd - alpha_p for starboard followers
(alpha_d > 0) and alpha_p - alpha_pd for port followers (alpha_d < 0), so that
alpha_e > 0 always means "the follower is ahead of its slot".
"""

from __future__ import annotations

import math
from typing import NamedTuple

import torch
from torch import Tensor

from usv_marl.vessel import VesselState, wrap_angle


class PathErrors(NamedTuple):
    x_e: Tensor
    y_e: Tensor
    psi_e: Tensor
    x_e_dot: Tensor
    y_e_dot: Tensor
    psi_e_dot: Tensor


def path_angle(start: Tensor, end: Tensor) -> Tensor:
    """gamma_p for paths given as (..., 2) start and end points."""
    d = end - start
    return torch.atan2(d[..., 1], d[..., 0])


def path_errors(s: VesselState, end: Tensor, gamma_p: Tensor) -> PathErrors:
    """Errors of the letter's Fig. 2 and their time derivatives (from eta_dot = J(psi) nu)."""
    cg, sg = torch.cos(gamma_p), torch.sin(gamma_p)
    dx = s.x - end[..., 0]
    dy = s.y - end[..., 1]
    c, sn = torch.cos(s.psi), torch.sin(s.psi)
    x_dot = s.u * c - s.v * sn
    y_dot = s.u * sn + s.v * c
    return PathErrors(
        x_e=dx * cg + dy * sg,
        y_e=-dx * sg + dy * cg,
        psi_e=wrap_angle(gamma_p - s.psi),
        x_e_dot=x_dot * cg + y_dot * sg,
        y_e_dot=-x_dot * sg + y_dot * cg,
        psi_e_dot=-s.r,
    )


def offset_path(start: Tensor, end: Tensor, offset: Tensor | float) -> tuple[Tensor, Tensor]:
    """The path parallel to start -> end, shifted ``offset`` metres to starboard."""
    g = path_angle(start, end)
    n = torch.stack((-torch.sin(g), torch.cos(g)), dim=-1)  # starboard unit normal in NED
    off = torch.as_tensor(offset, dtype=start.dtype, device=start.device).unsqueeze(-1)
    return start + off * n, end + off * n


class BearingErrors(NamedTuple):
    alpha_p: Tensor
    alpha_e: Tensor
    alpha_e_dot: Tensor


def bearing_errors(
    leader: VesselState, follower: VesselState, alpha_d: Tensor, gamma_p: Tensor
) -> BearingErrors:
    """alpha_p, alpha_e (sign rule above) and alpha_e_dot, all in radians."""
    dx = follower.x - leader.x
    dy = follower.y - leader.y
    vxl = leader.u * torch.cos(leader.psi) - leader.v * torch.sin(leader.psi)
    vyl = leader.u * torch.sin(leader.psi) + leader.v * torch.cos(leader.psi)
    vxf = follower.u * torch.cos(follower.psi) - follower.v * torch.sin(follower.psi)
    vyf = follower.u * torch.sin(follower.psi) + follower.v * torch.cos(follower.psi)
    alpha_p = torch.atan2(dy, dx)
    alpha_p_dot = (dx * (vyf - vyl) - dy * (vxf - vxl)) / (dx * dx + dy * dy).clamp_min(1e-9)
    sign = torch.where(alpha_d > 0, 1.0, -1.0).to(dx.dtype)
    alpha_e = sign * wrap_angle(alpha_d + gamma_p - alpha_p)
    return BearingErrors(alpha_p, alpha_e, -sign * alpha_p_dot)


def slot_damping_gain(offset: float, alpha_d_deg: float) -> float:
    """rho_d / |sin alpha_d| (m per rad): the along-track speed of a follower relative to
    its leader per unit of bearing rate, at its slot (docs/model.md, "A damped eq. (5)").

    On parallel paths a follower at distance rho and bearing alpha moving v_rel faster along
    track sees d alpha/dt = sin(alpha) v_rel / rho, so v_rel = (rho / |sin alpha|) alpha_e_dot;
    at the slot rho_d = |offset| / |sin alpha_d| (a slot's alpha_d is never 0 or 180 deg:
    FleetConfig checks it). A slot on the leader's path (offset 0): 0."""
    s = math.sin(math.radians(alpha_d_deg))
    return 0.0 if offset == 0.0 else abs(offset) / (s * s)


PF_OBSERVATION = ("psi_e", "psi_e_dot", "y_e", "y_e_dot", "x_e", "x_e_dot")
PF_OBSERVATION_INTEGRAL = PF_OBSERVATION + ("y_int",)
# The inputs that change sign when the scene is mirrored about the path (y -> -y in the path
# frame): the cross-track and heading errors, their rates and y_int. Every law of the letter
# and course-based LOS is odd under that mirror, r_d(M X) = -r_d(X) (docs/model.md, "A
# mirror-odd PFACN"); x_e and x_e_dot keep their sign.
PF_MIRROR_FLIPS = ("psi_e", "psi_e_dot", "y_e", "y_e_dot", "y_int")


def pf_mirror(obs_dim: int) -> list[float]:
    """The diagonal of the mirror M about the path for an X_PF of ``obs_dim`` inputs (the
    letter's six, or seven with y_int): -1 for the inputs of ``PF_MIRROR_FLIPS``, else +1."""
    if int(obs_dim) not in (len(PF_OBSERVATION), len(PF_OBSERVATION_INTEGRAL)):
        raise ValueError(f"pf_mirror: X_PF has 6 or 7 inputs, got {obs_dim}")
    return [-1.0 if n in PF_MIRROR_FLIPS else 1.0 for n in PF_OBSERVATION_INTEGRAL[: int(obs_dim)]]


# The PFACN's optional seventh input (env.pf_integral; not in the letter, docs/training.md):
# a banded, leaky integral of y_e. Only the last metre or so is integrated, so the state
# carries the steady offset a disturbance leaves and not the approach from far off
# (ILOS's conditional integrator, tried first, carries the approach and did worse still);
# the leak bounds it when the policy does not use it.
PF_INTEGRAL_BAND = 1.0  # b, m
PF_INTEGRAL_LEAK = 20.0  # T, s


def pf_integral_rate(y_e: Tensor, y_int: Tensor) -> Tensor:
    """y_int_dot = y_e exp(-(y_e / b)^2 / 2) - y_int / T (m/s)."""
    b = PF_INTEGRAL_BAND
    return y_e * torch.exp(-0.5 * (y_e / b) ** 2) - y_int / PF_INTEGRAL_LEAK


def pf_integral_step(y_int: Tensor, y_e: Tensor, dt: float) -> Tensor:
    """y_int after one period of dt (explicit Euler)."""
    return y_int + dt * pf_integral_rate(y_e, y_int)


def pf_observation(e: PathErrors, y_int: Tensor | None = None) -> Tensor:
    """The PFACN state X_PF = [psi_e, psi_e_dot, y_e, y_e_dot, x_e, x_e_dot] (SI), shape (..., 6),
    with the integral y_int appended as a seventh input when it is given."""
    parts = (e.psi_e, e.psi_e_dot, e.y_e, e.y_e_dot, e.x_e, e.x_e_dot)
    return torch.stack(parts if y_int is None else parts + (y_int,), dim=-1)


def course_error(y_e_dot: Tensor, x_e_dot: Tensor) -> Tensor:
    """chi_e = atan2(y_e_dot, |x_e_dot|) (rad): the course over ground relative to the path,
    read from X_PF (Fossen 2011, ch. 10; docs/model.md "Course-based LOS"). It includes the
    drift a current causes, which the heading error psi_e does not."""
    return torch.atan2(y_e_dot, x_e_dot.abs())


def los_course(y_e: Tensor, delta: float) -> Tensor:
    """chi_d = -atan(y_e / Delta) (rad): the desired course relative to the path of LOS
    guidance with look-ahead distance Delta (m)."""
    return -torch.atan(y_e / delta)


def observed_errors(obs: Tensor, names: tuple[str, ...]) -> PathErrors:
    """The path errors in an observation (..., D) whose columns are named ``names`` (e.g.
    ``FleetTask.pf_obs_names``): the inverse of ``pf_observation``, read by name."""
    return PathErrors(**{k: obs[..., names.index(k)] for k in PathErrors._fields})

"""Guidance laws that produce the yaw-rate command r_d: LOS, PLOS, ILOS, ALOS and CLOS.

Every law but CLOS is heading based: it produces a desired heading psi_d, and one shared
conversion (``HeadingToYawRate``) turns psi_d into r_d:

    r_d = sat( psi_d_dot + k_psi * wrap(psi_d - psi), +-r_max )

with psi_d_dot the wrapped backward difference of psi_d over the guidance period
(zero at the first step after a reset). See ``docs/model.md`` for why.

Laws (NED, y_e > 0 to starboard, docs/model.md, "Guidance baselines"):

- LOS   (Fossen 2011):              psi_d = gamma_p - atan(y_e / Delta)
- ILOS  (Borhaug et al. 2008):      psi_d = gamma_p - atan((y_e + kappa y_int) / Delta),
                                    y_int_dot = Delta y_e / (Delta^2 + (y_e + kappa y_int)^2)
- ALOS  (Fossen 2023):              psi_d = gamma_p - beta_hat - atan(y_e / Delta),
                                    beta_hat_dot = gamma Delta y_e / sqrt(Delta^2 + y_e^2)
- PLOS  (Niu et al. 2016):          heading update psi <- psi + k1 wrap(theta_d - psi) - k2 y_e,
                                    theta_d the line-of-sight angle from the vessel to the end
                                    point (pure pursuit). Its fixed point is the desired heading
                                    psi_d = theta_d - (k2 / k1) y_e, which goes through the same
                                    conversion as the other laws.
- CLOS  (course-based LOS, Fossen 2011, ch. 10): steers the course chi (the direction of
                                    the velocity over ground) instead of the heading, so the
                                    crab angle beta = chi - psi that a current causes is
                                    compensated without an integral. A static function of X_PF:
                                    chi_e = atan2(y_e_dot, |x_e_dot|),
                                    r_d = sat(k_chi (-atan(y_e / Delta) - chi_e), +-r_max);
                                    with course_lead T_c, chi_e + T_c r in place of chi_e.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import NamedTuple

import torch
from torch import Tensor

from usv_marl.geometry import PathErrors, course_error, los_course
from usv_marl.vessel import VesselState, wrap_angle


class GuidanceState(NamedTuple):
    psi_d_prev: Tensor  # previous desired heading (for psi_d_dot)
    started: Tensor  # bool: psi_d_prev is valid
    integ: Tensor  # y_int (ILOS) or beta_hat (ALOS); unused by LOS and PLOS


def init_guidance_state(batch_shape, device=None, dtype=torch.float32) -> GuidanceState:
    z = torch.zeros(batch_shape, device=device, dtype=dtype)
    return GuidanceState(z, torch.zeros(batch_shape, device=device, dtype=torch.bool), z.clone())


def reset_guidance_state(st: GuidanceState, mask: Tensor) -> GuidanceState:
    return GuidanceState(
        torch.where(mask, torch.zeros_like(st.psi_d_prev), st.psi_d_prev),
        st.started & ~mask,
        torch.where(mask, torch.zeros_like(st.integ), st.integ),
    )


@dataclass
class HeadingToYawRate:
    """The shared psi_d -> r_d conversion of every heading-based law."""

    k_psi: float = 1.0
    r_max: float = 0.5

    def __call__(self, psi_d: Tensor, psi: Tensor, st: GuidanceState, dt: float):
        k = self.k_psi
        psi_d_dot = torch.where(
            st.started, wrap_angle(psi_d - st.psi_d_prev) / dt, torch.zeros_like(psi_d)
        )
        r_d = (psi_d_dot + k * wrap_angle(psi_d - psi)).clamp(-self.r_max, self.r_max)
        return r_d, st._replace(psi_d_prev=psi_d, started=torch.ones_like(st.started))


@dataclass
class GuidanceLaw:
    """Base: ``step(state, errors, vessel, gamma_p, end, dt) -> (r_d, new_state)``."""

    heading: HeadingToYawRate

    name = "base"

    def desired_heading(
        self,
        st: GuidanceState,
        e: PathErrors,
        s: VesselState,
        gamma_p: Tensor,
        end: Tensor,
        dt: float,
    ):
        raise NotImplementedError

    def step(
        self,
        st: GuidanceState,
        e: PathErrors,
        s: VesselState,
        gamma_p: Tensor,
        end: Tensor,
        dt: float,
    ):
        psi_d, integ = self.desired_heading(st, e, s, gamma_p, end, dt)
        r_d, st = self.heading(psi_d, s.psi, st, dt)
        return r_d, st._replace(integ=integ)


@dataclass
class LOS(GuidanceLaw):
    delta: float
    name = "los"

    def desired_heading(self, st, e, s, gamma_p, end, dt):
        return gamma_p + los_course(e.y_e, self.delta), st.integ


@dataclass
class ILOS(GuidanceLaw):
    delta: float
    kappa: float
    name = "ilos"

    def desired_heading(self, st, e, s, gamma_p, end, dt):
        y_i = st.integ
        arg = e.y_e + self.kappa * y_i
        y_i_dot = self.delta * e.y_e / (self.delta**2 + arg * arg)
        return gamma_p + los_course(arg, self.delta), y_i + dt * y_i_dot


@dataclass
class ALOS(GuidanceLaw):
    delta: float
    gamma: float
    name = "alos"

    def desired_heading(self, st, e, s, gamma_p, end, dt):
        b = st.integ
        b_dot = self.gamma * self.delta * e.y_e / torch.sqrt(self.delta**2 + e.y_e * e.y_e)
        return gamma_p - b + los_course(e.y_e, self.delta), b + dt * b_dot


@dataclass
class PLOS(GuidanceLaw):
    k1: float
    k2: float
    name = "plos"

    def desired_heading(self, st, e, s, gamma_p, end, dt):
        theta_d = torch.atan2(end[..., 1] - s.y, end[..., 0] - s.x)
        return theta_d - (self.k2 / self.k1) * e.y_e, st.integ


@dataclass
class CLOS(GuidanceLaw):
    """Course-based LOS: r_d = sat(k_chi (chi_d - chi_e), +-r_max) with the desired course
    relative to the path chi_d = -atan(y_e / Delta) and the measured one
    chi_e = atan2(y_e_dot, |x_e_dot|) (docs/model.md). It reads only y_e, y_e_dot and x_e_dot
    of X_PF (and psi_e_dot with a lead, below): the drift a current causes is already in
    y_e_dot, so no crab-angle estimate is needed. It has no state and does not use the heading
    conversion's psi_d_dot term.

    With ``course_lead`` T_c > 0 (s; not in Fossen's law, docs/model.md) it feeds back the
    course predicted T_c ahead by the yaw rate, chi_e + T_c r with r = -psi_e_dot: in a hard
    turn the sway velocity lags the yaw, so the course goes on turning after the heading has
    stopped; the lead damps that overshoot. r is zero in a steady state, so the lead leaves no
    offset."""

    delta: float
    k_chi: float
    course_lead: float
    name = "clos"

    def step(self, st, e, s, gamma_p, end, dt):
        chi_e = course_error(e.y_e_dot, e.x_e_dot) - self.course_lead * e.psi_e_dot
        r_d = (self.k_chi * (los_course(e.y_e, self.delta) - chi_e)).clamp(
            -self.heading.r_max, self.heading.r_max
        )
        return r_d, st


GUIDANCE_LAWS = {"los": LOS, "ilos": ILOS, "alos": ALOS, "plos": PLOS, "clos": CLOS}


def make_guidance(cfg) -> GuidanceLaw:
    """Build the baseline law ``cfg.name`` from a ``GuidanceConfig`` (conf/guidance/NAME.yaml):
    the shared heading conversion from ``k_psi`` and ``r_max``, and every other field of the
    law's dataclass from the config key of the same name (``ddpg`` lives in usv_marl.agents)."""
    law = GUIDANCE_LAWS.get(cfg.name)
    if law is None:
        raise ValueError(f"unknown guidance law {cfg.name!r} (known: {', '.join(GUIDANCE_LAWS)})")
    h = HeadingToYawRate(k_psi=cfg.k_psi, r_max=cfg.r_max)
    params = {f.name: getattr(cfg, f.name) for f in fields(law) if f.name != "heading"}
    return law(h, **params)

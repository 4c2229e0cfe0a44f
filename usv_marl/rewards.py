"""Rewards of the letter (PFACN and FACN) and the potential function of eq. (5).

Units follow the letter's rewards (docs/model.md, "Frames and units"): psi_e and alpha_e in
*degrees*, x_e and y_e in metres, r_d_dot in rad/s^2 (backward difference of the
commanded yaw rate over one control period). Inputs to these functions are in SI
(radians); conversion happens here and only here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import torch
from torch import Tensor

DEG = 180.0 / math.pi


@dataclass(frozen=True)
class PFRewardParams:
    """r_PF = lambda_x r_xe + lambda_y r_ye - c r_d_dot^2 (|psi_e| < 90 deg), else r_psi_e,
    with r_ye = exp(-0.5 (y_e / sigma_y)^2).

    Source task: lambda_x = 1, lambda_y = 1, c = 0. Target task: 0.5, 1.5, 0.02. The letter's
    r_ye is exp(-0.5 y_e^2) with y_e in metres: sigma_y = 1 m (a narrower kernel is an option of
    a stage's reward, not in the letter; docs/training.md).
    """

    lambda_x: float = 1.0
    lambda_y: float = 1.0
    c: float = 0.0
    sigma_y: float = 1.0  # m, the width of r_ye


def sigma_y_error(sigma_y: float) -> str | None:
    """Why ``sigma_y`` cannot be the width of r_ye (one line), or None: the check the training
    config and the envs share."""
    if math.isfinite(sigma_y) and sigma_y > 0:
        return None
    return f"must be a finite width > 0 m, got {sigma_y}"


SOURCE_REWARD = PFRewardParams(1.0, 1.0, 0.0)
TARGET_REWARD = PFRewardParams(0.5, 1.5, 0.02)


# The parts of each reward, in the order of its ``parts`` tensor; they add up to the reward.
PF_REWARD_PARTS = ("r_xe", "r_ye", "r_psi_e", "rate_penalty")
F_REWARD_PARTS = ("r_alpha", "alpha_dot_penalty")
# The PF reward's parts with unit weights (lambda_x = lambda_y = c = 1): every r_PF is the same
# weighted sum of them (pf_reward_from_basis), so a stored transition can be relabelled with
# another stage's reward (algorithm.transfer_replay)
PF_REWARD_BASIS = ("unit_r_xe", "unit_r_ye", "unit_r_psi_e", "unit_rate_penalty")


class PFRewardTerms(NamedTuple):
    reward: Tensor
    # (..., 4), PF_REWARD_PARTS: lambda_x exp(-0.001 x_e^2) and lambda_y exp(-0.5 y_e^2) where
    # |psi_e| < 90 deg (else 0), -exp(0.1 (|psi_e|_deg - 180)) where |psi_e| >= 90 deg (else 0),
    # and -c r_d_dot^2 where |psi_e| < 90 deg (else 0)
    parts: Tensor
    # (..., 4), PF_REWARD_BASIS: the parts with lambda_x = lambda_y = c = 1
    basis: Tensor


class FRewardTerms(NamedTuple):
    reward: Tensor
    # (..., 2), F_REWARD_PARTS: exp(-0.5 alpha_e^2), and -0.2 |alpha_e_dot| where |alpha_e| < 1 deg
    parts: Tensor


def pf_reward(
    x_e: Tensor, y_e: Tensor, psi_e: Tensor, r_d_dot: Tensor, p: PFRewardParams
) -> PFRewardTerms:
    """The PFACN reward of the letter, both branches, with its parts for logging."""
    psi_deg = psi_e.abs() * DEG
    r_xe = torch.exp(-0.001 * x_e * x_e)
    q = y_e / p.sigma_y  # exact for the letter's sigma_y = 1 m
    r_ye = torch.exp(-0.5 * q * q)
    pen = p.c * r_d_dot * r_d_dot
    r_psi = -torch.exp(0.1 * (psi_deg - 180.0))
    near = psi_deg < 90.0
    reward = torch.where(near, p.lambda_x * r_xe + p.lambda_y * r_ye - pen, r_psi)
    zero = torch.zeros_like(reward)
    parts = torch.stack(
        (
            torch.where(near, p.lambda_x * r_xe, zero),
            torch.where(near, p.lambda_y * r_ye, zero),
            torch.where(near, zero, r_psi),
            torch.where(near, -pen, zero),
        ),
        dim=-1,
    )
    basis = torch.stack(
        (
            torch.where(near, r_xe, zero),
            torch.where(near, r_ye, zero),
            torch.where(near, zero, r_psi),
            torch.where(near, -r_d_dot * r_d_dot, zero),
        ),
        dim=-1,
    )
    return PFRewardTerms(reward, parts, basis)


def pf_reward_from_basis(basis: Tensor, p: PFRewardParams) -> Tensor:
    """r_PF of the weights ``p`` from unit-weight parts (``PFRewardTerms.basis``, (..., 4)):
    lambda_x r_xe + lambda_y r_ye - c r_d_dot^2 where |psi_e| < 90 deg, else r_psi_e. The sum is
    linear, so it holds for discounted n-step sums of the basis too."""
    b = basis.unbind(-1)
    return p.lambda_x * b[0] + p.lambda_y * b[1] + b[2] + p.c * b[3]


def formation_reward(alpha_e: Tensor, alpha_e_dot: Tensor) -> FRewardTerms:
    """r_F = exp(-0.5 alpha_e^2) if |alpha_e| >= 1 deg, else exp(-0.5 alpha_e^2) - 0.2 |alpha_e_dot|
    (alpha_e in degrees, alpha_e_dot in degrees per second), with its two parts."""
    a = alpha_e * DEG
    base = torch.exp(-0.5 * a * a)
    rate = torch.where(a.abs() >= 1.0, torch.zeros_like(a), -0.2 * (alpha_e_dot * DEG).abs())
    reward = torch.where(a.abs() >= 1.0, base, base - 0.2 * (alpha_e_dot * DEG).abs())
    return FRewardTerms(reward, torch.stack((base, rate), dim=-1))


def potential_speed(alpha_e: Tensor) -> Tensor:
    """zeta_u(alpha_e) of eq. (5), in m/s, for alpha_e in radians (evaluated in degrees):

        zeta_u = rho_h(-a) phi(-a)  for -1 < a < 0,   -rho_h(a) phi(a)  for 0 < a < 1,   0 otherwise
        rho_h(a) = (1 + cos(pi (a - 1) / 4)) / 5,     phi(a) = a / sqrt(1 + a^2)

    Negative when the follower is ahead of its slot (alpha_e > 0): slow down.
    """
    a = alpha_e * DEG
    m = a.abs()
    rho = 0.2 * (1.0 + torch.cos(math.pi * (m - 1.0) / 4.0))
    phi = m / torch.sqrt(1.0 + m * m)
    return torch.where(m < 1.0, -torch.sign(a) * rho * phi, torch.zeros_like(a))


def formation_speed_command(
    alpha_e: Tensor,
    u_drl: Tensor,
    u_c: Tensor,
    damping: Tensor | None = None,
    u_max: float = math.inf,
) -> Tensor:
    """The switch after eq. (5): u_d = u_DRL if |alpha_e| >= 1 deg, else u_c + zeta_u(alpha_e).

    ``damping`` (m/s, not in the letter): a term added inside the band, the damped eq. (5)'s
    -(rho_d / |sin alpha_d|) alpha_e_dot, the sum then held in [0, ``u_max``] (docs/model.md,
    "A damped eq. (5)")."""
    inside = u_c + potential_speed(alpha_e)
    if damping is not None:
        inside = (inside + damping).clamp(0.0, u_max)
    return torch.where(alpha_e.abs() * DEG < 1.0, inside, u_drl)

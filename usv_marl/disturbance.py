"""Environmental disturbance omega(t) and model uncertainty Delta(eta, nu).

Both are taken from the letter's "Results and discussions" section:

    omega(t) = [0.6 sin(0.7 t) + 1.8 cos(0.05 t) - 2,
                1.5 sin(0.06 t) + 0.4 cos(0.6 t) - 3,
                0]                                          (earth frame, N, N, N m)
    Delta(eta, nu) = [0.8, 0.2 r^2, 0.2 u^2 + sin(v) + 0.1 v r]   (body frame)

omega is rotated into the body frame with J(psi)^T, Delta enters the body-frame force
balance of eq. (1) directly (it is part of d_sum in the letter's rewriting of the model).
The controller never sees either: it only uses the nominal model and measured nu.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from usv_marl.vessel import BodyForce, VesselState


def omega_earth(t: Tensor) -> tuple[Tensor, Tensor]:
    """North and east components of the letter's omega(t) (its yaw component is zero)."""
    w_n = 0.6 * torch.sin(0.7 * t) + 1.8 * torch.cos(0.05 * t) - 2.0
    w_e = 1.5 * torch.sin(0.06 * t) + 0.4 * torch.cos(0.6 * t) - 3.0
    return w_n, w_e


def gain_range_error(v) -> str | None:
    """Why ``v`` cannot be the [low, high] range of the amplitude factor k_w
    (``random_disturbance_scale``; one line), or None: the check the training config and the
    envs share."""
    try:
        k = [float(x) for x in v]
    except (TypeError, ValueError):  # a scalar or a non-number: named, not raised
        k = None
    if k is not None and len(k) == 2 and 0.0 <= k[0] <= k[1] and math.isfinite(k[1]):
        return None
    return f"must be [low, high] with 0 <= low <= high (a factor on omega's amplitude), got {v!r}"


@dataclass
class ExternalForces:
    """d = J(psi)^T omega(t + t0) * scale_w * k_w + Delta(eta, nu) * scale_d (an ``ExternalForce``).

    ``time_offset`` t0 is a tensor broadcastable to the batch: a per-vehicle random phase
    during training, a scalar time offset in evaluation. ``gain`` k_w is a per-vehicle factor
    on omega's amplitude, broadcastable the same way: a random amplitude per training episode
    (``random_disturbance_scale``, not in the letter), 1 otherwise.
    """

    disturbance: bool = True
    disturbance_scale: float = 1.0
    uncertainty: bool = True
    uncertainty_scale: float = 1.0
    time_offset: Tensor | float = 0.0
    gain: Tensor | float = 1.0

    @property
    def active(self) -> bool:
        return self.disturbance or self.uncertainty

    def drawn(self, time_offset: Tensor | float, gain: Tensor | float = 1.0) -> ExternalForces:
        """These forces with each vehicle's own phase t0 and amplitude factor k_w."""
        return ExternalForces(
            self.disturbance,
            self.disturbance_scale,
            self.uncertainty,
            self.uncertainty_scale,
            time_offset,
            gain,
        )

    def earth(self, t: Tensor):
        """omega(t + t0) (north, east), scaled by scale_w k_w; None when the disturbance is off."""
        if not self.disturbance:
            return None
        w_n, w_e = omega_earth(t + self.time_offset)
        k = self.disturbance_scale * self.gain
        return k * w_n, k * w_e

    def body(self, s: VesselState, c: Tensor, sn: Tensor, w) -> BodyForce:
        """Body-frame force: J(psi)^T omega plus Delta(eta, nu)."""
        zero = torch.zeros_like(s.u)
        X, Y, N = zero, zero, zero
        if w is not None:
            w_n, w_e = w
            X = c * w_n + sn * w_e
            Y = c * w_e - sn * w_n
        if self.uncertainty:
            k = self.uncertainty_scale
            X = X + k * 0.8
            Y = Y + k * 0.2 * s.r * s.r
            N = N + k * (0.2 * s.u * s.u + torch.sin(s.v) + 0.1 * s.v * s.r)
        return BodyForce(X, Y, N)

    def __call__(self, t: Tensor, s: VesselState) -> BodyForce:
        return self.body(s, torch.cos(s.psi), torch.sin(s.psi), self.earth(t))

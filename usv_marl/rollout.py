"""Closed-loop runs of a path-following guidance law on the batched core.

``simulate_route`` drives a ``FleetCore`` (batch of B vessels, e.g. one scenario or many
variants at once) with a guidance policy along waypoint routes and records the time series;
``simulate_pf`` is its single-segment case. ``usv_marl.metrics`` turns the series into the
numbers of ``metrics.json``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import torch
from torch import Tensor

from usv_marl.controller import RBFController
from usv_marl.core import FleetCore
from usv_marl.geometry import PathErrors, path_errors
from usv_marl.guidance import GuidanceLaw, init_guidance_state, reset_guidance_state
from usv_marl.rewards import TARGET_REWARD, PFRewardParams, pf_reward
from usv_marl.route import advance, current_leg, leg_ended
from usv_marl.vessel import VesselState


class PFGuidance(Protocol):
    """Anything that maps path errors to a yaw-rate command r_d, with its own state."""

    def reset(self, batch_shape, device, dtype) -> None: ...

    def restart(self, mask: Tensor) -> None:
        """Restart the state of the vessels where ``mask`` is set (a leg switch of a route)."""

    def __call__(
        self, e: PathErrors, s: VesselState, gamma_p: Tensor, end: Tensor, dt: float
    ) -> Tensor: ...


@dataclass
class BaselineGuidance:
    """A stateful wrapper around a ``GuidanceLaw`` (LOS, PLOS, ILOS, ALOS)."""

    law: GuidanceLaw

    def reset(self, batch_shape, device, dtype) -> None:
        self.state = init_guidance_state(batch_shape, device, dtype)

    def restart(self, mask):
        self.state = reset_guidance_state(self.state, mask)

    def __call__(self, e, s, gamma_p, end, dt):
        r_d, self.state = self.law.step(self.state, e, s, gamma_p, end, dt)
        return r_d


SERIES = (
    "t",
    "x",
    "y",
    "psi",
    "u",
    "v",
    "r",
    "u_d",
    "r_d",
    "x_e",
    "y_e",
    "psi_e",
    "tau_u",
    "tau_r",
    "tau_u_cmd",
    "tau_r_cmd",
    "W1_norm",
    "W3_norm",
    "reward_target",
    "leg",
    "completed",
)
# recorded at each step; reward_target, the reward of the step, is known once it has been taken
STEP_SERIES = tuple(k for k in SERIES if k != "reward_target")


def simulate_pf(
    core: FleetCore,
    guidance: PFGuidance,
    start: Tensor,
    end: Tensor,
    pose: tuple,
    speed: Tensor | float,
    duration: float,
    velocity: tuple = (0.0, 0.0, 0.0),
    reward: PFRewardParams = TARGET_REWARD,
    noise: tuple[float, float, int] | None = None,
    time_offset: Tensor | float = 0.0,
) -> dict[str, np.ndarray]:
    """Run the closed loop on the straight path ``start`` -> ``end`` (the route of two
    waypoints, ``simulate_route``) for ``duration`` seconds; arrays of shape (T, *batch).

    ``start``/``end`` are (2,) or (*batch, 2) tensors, ``pose`` = (x, y, psi[rad])."""
    dev, dt_ = core.device, core.dtype
    start = torch.as_tensor(start, device=dev, dtype=dt_).expand(*core.batch_shape, 2)
    end = torch.as_tensor(end, device=dev, dtype=dt_).expand(*core.batch_shape, 2)
    waypoints = torch.stack((start, end), dim=-2)
    return simulate_route(
        core,
        guidance,
        waypoints,
        0,
        None,
        "circle",
        pose,
        speed,
        duration,
        velocity,
        reward,
        noise,
        time_offset,
    )


@torch.no_grad()
def simulate_route(
    core: FleetCore,
    guidance: PFGuidance,
    waypoints: Tensor,
    last_leg: Tensor | int,
    radius: float | None,
    switching: str,
    pose: tuple,
    speed: Tensor | float,
    duration: float,
    velocity: tuple = (0.0, 0.0, 0.0),
    reward: PFRewardParams = TARGET_REWARD,
    noise: tuple[float, float, int] | None = None,
    time_offset: Tensor | float = 0.0,
    stop_when_completed: bool = False,
) -> dict[str, np.ndarray]:
    """Run the closed loop along waypoint routes for ``duration`` seconds; returns arrays of
    shape (T, *batch).

    ``waypoints`` (W, 2) or (*batch, W, 2), ``last_leg`` the index of each route's last leg
    (W - 2 unless routes are padded), ``radius`` and ``switching`` the leg switch of
    ``usv_marl.route`` (``radius`` None: a path, not a route: no switch, no completion, and
    nothing spent on them); ``pose`` = (x, y, psi[rad]). Row k holds the state at t_k, the
    commands issued at t_k (from the errors to the leg in force at t_k) and the inputs applied
    over [t_k, t_k + dt); ``leg`` is that leg and ``completed`` whether the last leg's end was
    reached by t_k; ``reward_target`` is the reward the envs give that step (``FleetTask``):
    r_PF of the errors at t_k+1, to the leg in force then, with r_d_dot = (r_d,k - r_d,k-1) / dt
    and r_d,-1 = 0 (tests/test_one_reward_path.py). At a switch the guidance law restarts its state (``restart``,
    docs/model.md). ``noise = (y_e_std [m], psi_std [rad], seed)``: the guidance law sees
    y_e and psi with white Gaussian errors (its measured pose is moved across the path and
    turned); the recorded errors, rewards and metrics are the true ones. ``time_offset`` t0
    (s; a float or a batch-shaped tensor) is the phase of the disturbance: the vessels feel
    omega(t + t0). With ``stop_when_completed`` the run ends once every route is completed.
    """
    dev, dt_ = core.device, core.dtype
    waypoints = torch.as_tensor(waypoints, device=dev, dtype=dt_)
    waypoints = waypoints.expand(*core.batch_shape, *waypoints.shape[-2:])
    last_leg = torch.as_tensor(last_leg, device=dev, dtype=torch.long).expand(core.batch_shape)
    leg = torch.zeros(core.batch_shape, device=dev, dtype=torch.long)
    completed = torch.zeros(core.batch_shape, device=dev, dtype=torch.bool)
    core.reset(*pose, *velocity, time_offset=time_offset)
    guidance.reset(core.batch_shape, dev, dt_)
    n = int(round(duration / core.dt))
    rec = {k: [] for k in STEP_SERIES}
    r_prev = torch.zeros(core.batch_shape, device=dev, dtype=dt_)  # r_d before t_0, as FleetTask
    r_d_dot = []
    has_w = hasattr(core.ctrl, "W1")
    zeros = torch.zeros(core.batch_shape, device=dev, dtype=dt_)
    u_d = torch.as_tensor(speed, device=dev, dtype=dt_).expand(core.batch_shape)
    gen = None
    if noise is not None and (noise[0] > 0 or noise[1] > 0):
        gen = torch.Generator(device="cpu").manual_seed(int(noise[2]))
    routed = radius is not None
    _, end, gamma_p = current_leg(waypoints, leg)
    for step in range(n):
        s = core.state
        e = path_errors(s, end, gamma_p)
        # the leg switch on the state the last step reached (usv_marl/route.py)
        if routed and step > 0:
            ended = leg_ended(s.x, s.y, e.x_e, end, radius, switching) & ~completed
            leg, switched, done = advance(leg, last_leg, ended)
            completed = completed | done
            if bool(switched.any()):
                guidance.restart(switched)
                _, end, gamma_p = current_leg(waypoints, leg)
                e = path_errors(s, end, gamma_p)
        if gen is None:
            r_d = guidance(e, s, gamma_p, end, core.dt)
        else:
            ny, npsi = (
                float(sd)
                * torch.randn(core.batch_shape, generator=gen, dtype=torch.float64).to(dev, dt_)
                for sd in noise[:2]
            )
            sm = s._replace(
                x=s.x - ny * torch.sin(gamma_p), y=s.y + ny * torch.cos(gamma_p), psi=s.psi + npsi
            )
            r_d = guidance(path_errors(sm, end, gamma_p), sm, gamma_p, end, core.dt)
        r_d_dot.append((r_d - r_prev) / core.dt)
        r_prev = r_d
        w1, w3 = RBFController.weight_norms(core.ctrl) if has_w else (zeros, zeros)
        info = core.step(u_d, r_d)
        row = (
            core.t - core.dt,
            s.x,
            s.y,
            s.psi,
            s.u,
            s.v,
            s.r,
            u_d,
            r_d,
            e.x_e,
            e.y_e,
            e.psi_e,
            info.tau_u,
            info.tau_r,
            info.tau_u_cmd,
            info.tau_r_cmd,
            w1,
            w3,
            leg,
            completed,
        )
        for k, val in zip(STEP_SERIES, row, strict=True):
            rec[k].append(val)
        # the first row at which every route is completed
        if stop_when_completed and bool(completed.all()):
            break
    # the reward of each step, as FleetTask gives it: r_PF of the errors the step reached (to the
    # leg in force after it) and of r_d_dot = (r_d,k - r_d,k-1) / dt
    s = core.state
    e = path_errors(s, end, gamma_p)
    if routed:
        ended = leg_ended(s.x, s.y, e.x_e, end, radius, switching) & ~completed
        leg, switched, _ = advance(leg, last_leg, ended)
        if bool(switched.any()):
            e = path_errors(s, *current_leg(waypoints, leg)[1:])
    after = [torch.stack((*rec[k][1:], getattr(e, k))) for k in ("x_e", "y_e", "psi_e")]
    rows = {k: torch.stack(v) for k, v in rec.items()}
    rows["reward_target"] = pf_reward(*after, torch.stack(r_d_dot), reward).reward
    out = {k: rows[k].cpu().numpy().astype(np.float64) for k in SERIES}
    out["has_weights"] = np.array(has_w)
    out["tau_u_max"] = np.array(core.tau_u_max)
    out["tau_r_max"] = np.array(core.tau_r_max)
    return out


def pose_from_config(initial_pose) -> tuple[float, float, float]:
    x, y, psi_deg = (float(a) for a in initial_pose)
    return x, y, math.radians(psi_deg)

"""Closed-loop runs of a path-following guidance law, on the envs' task logic.

``simulate_route`` drives a ``FleetTask`` of B single-vessel episodes (one scenario, or many
variants at once) with a guidance policy along waypoint routes and records the time series;
``simulate_pf`` is its single-segment case. Observations and rewards are the envs' own
(``FleetTask``). ``usv_marl.metrics`` turns the series into the numbers of ``metrics.json``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from torch import Tensor

from usv_marl.controller import RBFController
from usv_marl.geometry import PathErrors, observed_errors, path_errors
from usv_marl.guidance import GuidanceLaw, init_guidance_state, reset_guidance_state
from usv_marl.rewards import TARGET_REWARD, PFRewardParams
from usv_marl.vessel import VesselState


class PFGuidance(Protocol):
    """Anything that maps path errors to a yaw-rate command r_d, with its own state.

    ``y_int`` is the task's integral of y_e (``geometry.pf_integral_step``) when the law says
    it reads one (an ``integral`` attribute that is true), else None."""

    def reset(self, batch_shape, device, dtype) -> None: ...

    def restart(self, mask: Tensor) -> None:
        """Restart the state of the vessels where ``mask`` is set (a leg switch of a route)."""

    def __call__(
        self,
        e: PathErrors,
        s: VesselState,
        gamma_p: Tensor,
        end: Tensor,
        dt: float,
        y_int: Tensor | None = None,
    ) -> Tensor: ...


@dataclass
class BaselineGuidance:
    """A stateful wrapper around a ``GuidanceLaw`` (LOS, PLOS, ILOS, ALOS)."""

    law: GuidanceLaw

    def reset(self, batch_shape, device, dtype) -> None:
        self.state = init_guidance_state(batch_shape, device, dtype)

    def restart(self, mask):
        self.state = reset_guidance_state(self.state, mask)

    def __call__(self, e, s, gamma_p, end, dt, y_int=None):
        r_d, self.state = self.law.step(self.state, e, s, gamma_p, end, dt)
        return r_d


# the time series of a run, in the order of timeseries.csv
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


@dataclass(frozen=True)
class Plant:
    """The closed loop of a run: the ``vessel``, ``controller`` and ``sim`` configs and the
    scenario's ``disturbance`` and ``uncertainty`` blocks (None: off; ``usv_marl.config``)."""

    vessel: Any
    controller: Any
    sim: Any
    disturbance: Any = None
    uncertainty: Any = None

    @classmethod
    def of(cls, cfg, scenario=None) -> Plant:
        """The plant of an ``evaluate`` config, under ``scenario`` (default: ``cfg.scenario``)."""
        sc = cfg.scenario if scenario is None else scenario
        return cls(cfg.vessel, cfg.controller, cfg.sim, sc.disturbance, sc.uncertainty)


def pf_task(
    plant: Plant,
    episodes: int,
    reward: PFRewardParams,
    duration: float,
    route: tuple[list, float, str] | None = None,
    integral: bool = False,
):
    """A path-following ``FleetTask`` of ``episodes`` single-vessel episodes over ``plant``,
    scored with ``reward``, for ``reset_to`` to start; ``route`` = (one valid route's
    waypoints, acceptance radius, switching) makes it a routed task (None: a path, no switch
    and no completion); ``integral`` adds y_int to X_PF. The episodes never end early:
    corridor, action bound and truncation are out of the way of a fixed-duration run."""
    from usv_marl.envs.fleet import FleetConfig, FleetTask

    to_obj = lambda c: OmegaConf.to_object(c) if isinstance(c, DictConfig) else c
    off = lambda c: False if c is None else to_obj(c)
    where = {}
    if route is not None:
        where = {"route": route[0], "acceptance_radius": float(route[1]), "switching": route[2]}
    cfg = FleetConfig(
        task="path_following",
        num_followers=0,
        max_steps=max(1, int(round(duration / float(plant.sim.dt)))),
        corridor=math.inf,
        r_max=math.inf,
        lambda_x=reward.lambda_x,
        lambda_y=reward.lambda_y,
        c=reward.c,
        sigma_y=reward.sigma_y,
        pf_integral=integral,
        **where,
        sim=to_obj(plant.sim),
        vessel=to_obj(plant.vessel),
        controller=to_obj(plant.controller),
        disturbance=off(plant.disturbance),
        uncertainty=off(plant.uncertainty),
    )
    return FleetTask(cfg, num_envs=episodes)


def simulate_pf(
    plant: Plant,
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
    waypoints, ``simulate_route``) for ``duration`` seconds; arrays of shape (T, B).

    ``start``/``end`` are (2,) or (B, 2) tensors, ``pose`` = (x, y, psi[rad])."""
    start, end = (torch.as_tensor(p, dtype=torch.float64) for p in (start, end))
    lead = torch.broadcast_shapes(start.shape[:-1], end.shape[:-1])
    waypoints = torch.stack((start.expand(*lead, 2), end.expand(*lead, 2)), dim=-2)
    return simulate_route(
        plant,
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


def _episodes(*per_vessel) -> int:
    """B, the number of vessels that per-vessel arguments (scalars or (B,) tensors) describe."""
    shape = torch.broadcast_shapes(*(torch.as_tensor(a).shape for a in per_vessel))
    if len(shape) > 1:
        raise ValueError(f"one batch dimension of vessels expected, got shape {tuple(shape)}")
    return int(shape[0]) if shape else 1


@torch.no_grad()
def simulate_route(
    plant: Plant,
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
    """Run B vessels of ``plant`` along waypoint routes for ``duration`` seconds, each steered
    by ``guidance``; returns arrays of shape (T, B).

    The run drives ``FleetTask``, the envs' task logic (``pf_task``, ``FleetTask.reset_to``):
    the law sees what a policy sees in the env and every step gets the env's reward.
    ``waypoints`` (W, 2) or (B, W, 2), ``last_leg`` the index of each route's last leg
    (W - 2 unless routes are padded), ``radius`` and ``switching`` the leg switch of
    ``usv_marl.route`` (``radius`` None: a path, not a route: no switch, no completion);
    ``pose`` = (x, y, psi[rad]), ``velocity`` = (u, v, r), ``speed``, ``time_offset`` (the phase
    t0 of omega(t + t0), s) and ``last_leg``: floats or (B,) tensors. Row k holds the state at
    t_k, the commands issued at t_k (from the errors to the leg in force at t_k) and the inputs
    applied over [t_k, t_k + dt); ``leg`` is that leg and ``completed`` whether the last leg's
    end was reached by t_k; ``reward_target`` is the env's reward of that step: r_PF of the
    errors at t_k+1, to the leg in force then, with r_d_dot = (r_d,k - r_d,k-1) / dt and
    r_d,-1 = 0. At a switch the guidance law restarts its state (``restart``, docs/model.md).
    ``noise = (y_e_std [m], psi_std [rad], seed)``: the law sees y_e and psi with white Gaussian
    errors (its measured pose is moved across the path and turned); the recorded errors,
    rewards, metrics and the task's y_int are the true ones. With ``stop_when_completed`` the
    run ends once every route is completed.
    """
    waypoints = torch.as_tensor(waypoints, dtype=torch.float64)
    B = _episodes(torch.empty(waypoints.shape[:-2]), last_leg, speed, time_offset, *pose, *velocity)
    routed = radius is not None
    first = None
    if routed:  # the task checks one route; reset_to installs every vessel's own
        w0 = waypoints.expand(B, *waypoints.shape[-2:])[0]
        k0 = int(torch.as_tensor(last_leg).expand(B)[0])
        first = (w0[: k0 + 2].tolist(), float(radius), switching)
    task = pf_task(plant, B, reward, duration, first, bool(getattr(guidance, "integral", False)))
    dev, dt_, dt = task.device, task.dtype, task.dt
    col = lambda a: torch.as_tensor(a, device=dev, dtype=dt_).expand(B)[:, None]
    out = task.reset_to(
        tuple(col(p) for p in pose),
        waypoints.to(dev, dt_).expand(B, *waypoints.shape[-2:])[:, None],
        torch.as_tensor(last_leg, device=dev).expand(B)[:, None],
        torch.as_tensor(speed, device=dev, dtype=dt_).expand(B),
        tuple(col(v) for v in velocity),
        col(time_offset),
    )
    guidance.reset((B,), dev, dt_)
    names = task.pf_obs_names
    has_w = hasattr(task.core.ctrl, "W1")
    zeros = torch.zeros(B, device=dev, dtype=dt_)
    u_d = task.scen.speed
    gen = None
    if noise is not None and (noise[0] > 0 or noise[1] > 0):
        gen = torch.Generator(device="cpu").manual_seed(int(noise[2]))
    rec = {k: [] for k in SERIES}
    for _ in range(int(round(duration / dt))):
        s = _vessel(task.core.state)
        legs = task.legs()
        end, gamma_p = legs.end[:, 0], legs.gamma_p[:, 0]
        # what the law sees: the task's observation X_PF, by name
        seen = out.obs_pf[:, 0]
        e = observed_errors(seen, names)
        y_int = seen[:, names.index("y_int")] if "y_int" in names else None
        leg, completed = task.carry.leg[:, 0], task.carry.completed[:, 0]
        if gen is None:
            r_d = guidance(e, s, gamma_p, end, dt, y_int)
        else:
            ny, npsi = (
                float(sd) * torch.randn(B, generator=gen, dtype=torch.float64).to(dev, dt_)
                for sd in noise[:2]
            )
            sm = s._replace(
                x=s.x - ny * torch.sin(gamma_p), y=s.y + ny * torch.cos(gamma_p), psi=s.psi + npsi
            )
            r_d = guidance(path_errors(sm, end, gamma_p), sm, gamma_p, end, dt, y_int)
        w1, w3 = (
            (n[:, 0] for n in RBFController.weight_norms(task.core.ctrl))
            if has_w
            else (zeros, zeros)
        )
        t = task.core.t[:, 0]
        out = task.step(r_d[:, None].to(dt_), checked=True)
        tq = task.last_torques
        row = {
            "t": t,
            **{k: getattr(s, k) for k in ("x", "y", "psi", "u", "v", "r")},
            "u_d": u_d,
            "r_d": r_d,
            "x_e": e.x_e,
            "y_e": e.y_e,
            "psi_e": e.psi_e,
            **{k: getattr(tq, k)[:, 0] for k in ("tau_u", "tau_r", "tau_u_cmd", "tau_r_cmd")},
            "W1_norm": w1,
            "W3_norm": w3,
            "reward_target": out.reward[:, 0],
            "leg": leg,
            "completed": completed,
        }
        for k in SERIES:
            rec[k].append(row[k])
        switched = task.carry.leg[:, 0] != leg
        if bool(switched.any()):
            guidance.restart(switched)
        # the first row at which every route is completed
        if stop_when_completed and bool(completed.all()):
            break
    series = {k: torch.stack(v).cpu().numpy().astype(np.float64) for k, v in rec.items()}
    series["has_weights"] = np.array(has_w)
    series["tau_u_max"] = np.array(task.core.tau_u_max)
    series["tau_r_max"] = np.array(task.core.tau_r_max)
    return series


def _vessel(st: VesselState) -> VesselState:
    """The (B,) state of single-vessel episodes, from the task's (B, 1)."""
    return VesselState(*(a[:, 0] for a in st))


def pose_from_config(initial_pose) -> tuple[float, float, float]:
    x, y, psi_deg = (float(a) for a in initial_pose)
    return x, y, math.radians(psi_deg)

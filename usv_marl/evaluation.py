"""Closed-loop evaluation of a path-following guidance law, and the metrics of a run.

``simulate_pf`` drives a ``FleetCore`` (batch of B vessels, e.g. one scenario or many
variants at once) with a guidance policy for a fixed duration and records the time
series; ``pf_metrics`` turns one vessel's series into the numbers of ``metrics.json``.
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
from usv_marl.rewards import DEG, TARGET_REWARD, PFRewardParams, pf_reward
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
    reached by t_k. At a switch the guidance law restarts its state (``restart``,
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
    rec = {k: [] for k in SERIES}
    r_prev = None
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
        r_d_dot = zeros if r_prev is None else (r_d - r_prev) / core.dt
        r_prev = r_d
        rew = pf_reward(e.x_e, e.y_e, e.psi_e, r_d_dot, reward).reward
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
            rew,
            leg,
            completed,
        )
        for k, val in zip(SERIES, row):
            rec[k].append(val)
        # the first row at which every route is completed
        if stop_when_completed and bool(completed.all()):
            break
    out = {k: torch.stack(v).cpu().numpy().astype(np.float64) for k, v in rec.items()}
    out["has_weights"] = np.array(has_w)
    out["tau_u_max"] = np.array(core.tau_u_max)
    out["tau_r_max"] = np.array(core.tau_r_max)
    return out


def take(series: dict[str, np.ndarray], idx) -> dict[str, np.ndarray]:
    """One vessel's series (index ``idx`` into the batch axes)."""
    idx = idx if isinstance(idx, tuple) else (idx,)
    return {k: (v[(slice(None), *idx)] if v.ndim > 1 else v) for k, v in series.items()}


def _rms(a: np.ndarray) -> float | None:
    """RMS of a; None (not defined) for an empty window, e.g. "after 25 s" of a 20 s run."""
    return float(np.sqrt(np.mean(a * a))) if a.size else None


# the generalisation tests' criterion: |y_e| < 0.5 m held by 40 s
CONVERGED_BAND_M, CONVERGED_BY_S = 0.5, 40.0


def converged(settling_time_s: float | None, by: float = CONVERGED_BY_S) -> bool:
    """Whether a run settled (``settling_time``) by ``by`` seconds."""
    return settling_time_s is not None and settling_time_s <= by


def settling_time(t: np.ndarray, err: np.ndarray, band: float) -> float | None:
    """First time after which |err| < band holds to the end of the series (None if never)."""
    outside = np.nonzero(np.abs(err) >= band)[0]
    if outside.size == 0:
        return float(t[0])
    k = outside[-1] + 1
    return float(t[k]) if k < len(t) else None


def pf_metrics(s: dict[str, np.ndarray], dt: float) -> dict:
    """Metrics of one path-following run (series of one vessel, 1-D arrays)."""
    t, y_e = s["t"], s["y_e"]
    after25, after5 = t >= 25.0 - 1e-9, t >= 5.0 - 1e-9
    y0 = y_e[0]
    if abs(y0) > 1e-9:
        overshoot = float(max(0.0, np.max(-np.sign(y0) * y_e)))
    else:
        overshoot = float(np.max(np.abs(y_e)))
    sat = (np.abs(s["tau_u_cmd"]) > s["tau_u_max"]) | (np.abs(s["tau_r_cmd"]) > s["tau_r_max"])
    w_max = float(max(s["W1_norm"].max(), s["W3_norm"].max())) if bool(s["has_weights"]) else None
    # Final state: one step past the last record would need the post-step state; the last
    # recorded row (t = T - dt) is used, which is what the time series shows.
    return {
        "cross_track_rmse_after_25s": _rms(y_e[after25]),
        "cross_track_rmse": _rms(y_e),
        "max_overshoot_m": overshoot,
        "settling_time_s": settling_time(t, y_e, CONVERGED_BAND_M),
        "final_cross_track_m": float(y_e[-1]),
        "heading_error_final_deg": float(s["psi_e"][-1] * DEG),
        "surge_error_rmse": _rms((s["u_d"] - s["u"])[after5]),
        "yaw_rate_error_rmse": _rms((s["r_d"] - s["r"])[after5]),
        "tau_u_abs_max": float(np.abs(s["tau_u"]).max()),
        "tau_r_abs_max": float(np.abs(s["tau_r"]).max()),
        "tau_u_cmd_abs_max": float(np.abs(s["tau_u_cmd"]).max()),
        "tau_r_cmd_abs_max": float(np.abs(s["tau_r_cmd"]).max()),
        "saturation_fraction": float(sat.mean()),
        "weight_norm_max": w_max,
        "command_total_variation": float(np.abs(np.diff(s["r_d"])).sum()),
        "mean_reward_target": float(s["reward_target"].mean()),
        "duration_s": float(t[-1] + dt),
    }


def pf_episodes_summary(
    series: dict[str, np.ndarray],
    dt: float,
    by: float = CONVERGED_BY_S,
    band: float = CONVERGED_BAND_M,
    runaway: float = 5.0,
) -> dict:
    """Per-episode metrics (``pf_metrics`` of every vessel of a batched ``simulate_pf``) and
    their summary: how many converge (|y_e| < ``band`` held from ``by`` seconds or earlier to
    the end, the generalisation tests' criterion), the median and 90th percentile of the y_e
    RMSE after 25 s, and how many end more than ``runaway`` metres off the path (``runaway``)."""
    n = series["y_e"].shape[1]
    per = [pf_metrics(take(series, i), dt) for i in range(n)]
    settle = [settling_time(series["t"][:, i], series["y_e"][:, i], band) for i in range(n)]
    for m, t in zip(per, settle):
        m["settling_time_s"] = t
    rmse = np.array(
        [
            m["cross_track_rmse_after_25s"]
            for m in per
            if m["cross_track_rmse_after_25s"] is not None
        ]
    )
    converged_ = [converged(t, by) for t in settle]
    times = [t for t, c in zip(settle, converged_) if c]
    return {
        "episodes": n,
        "converged": int(sum(converged_)),
        "converged_fraction": float(np.mean(converged_)),
        "settling_time_median_s": float(np.median(times)) if times else None,
        "rmse_after_25s_median": float(np.median(rmse))
        if rmse.size
        else None,  # None: runs of 25 s or less
        "rmse_after_25s_p90": float(np.percentile(rmse, 90)) if rmse.size else None,
        "runaway": int(sum(abs(m["final_cross_track_m"]) > runaway for m in per)),
        "per_episode": [
            {
                k: m[k]
                for k in ("cross_track_rmse_after_25s", "settling_time_s", "final_cross_track_m")
            }
            for m in per
        ],
    }


def pose_from_config(initial_pose) -> tuple[float, float, float]:
    x, y, psi_deg = (float(a) for a in initial_pose)
    return x, y, math.radians(psi_deg)


ROUTE_LEG_SKIP_S = (
    15.0  # a leg's cross-track RMSE is taken after its first 15 s (the whole leg if shorter)
)


def route_metrics(
    s: dict[str, np.ndarray], turns: np.ndarray, dt: float, skip_s: float = ROUTE_LEG_SKIP_S
) -> dict:
    """Metrics of one vessel's run along a route (series of ``simulate_route`` or of the
    formation task, 1-D arrays ``t``, ``y_e``, ``leg``, ``completed``), with ``turns`` the
    route's signed turn at each inner waypoint (rad, ``route.turn_angles``).

    Per leg: when it began and how long it lasted, ``cross_track_rmse`` (after its first
    ``skip_s`` seconds, or over the whole leg if it is shorter), ``max_cross_track_m`` and
    ``turn_overshoot_m``, the largest excursion to the outside of the turn into it
    (max(0, -sign(turn) y_e); None for the first leg). Rows after completion do not count."""
    t, y_e = s["t"], s["y_e"]
    leg, done = s["leg"].astype(int), s["completed"] > 0.5
    k_done = np.nonzero(done)[0]
    legs = []
    for j in range(len(turns) + 1):
        rows = (leg == j) & ~done
        if not rows.any():
            legs.append(
                {
                    "leg": j,
                    "reached": False,
                    "start_s": None,
                    "duration_s": None,
                    "cross_track_rmse": None,
                    "max_cross_track_m": None,
                    "turn_overshoot_m": None,
                }
            )
            continue
        t_in = float(t[rows][0])
        duration = float(t[rows][-1] - t_in + dt)
        window = rows & (t >= t_in + skip_s - 1e-9) if duration > skip_s else rows
        over = None if j == 0 else float(max(0.0, np.max(-np.sign(turns[j - 1]) * y_e[rows])))
        legs.append(
            {
                "leg": j,
                "reached": True,
                "start_s": t_in,
                "duration_s": duration,
                "cross_track_rmse": _rms(y_e[window]),
                "max_cross_track_m": float(np.max(np.abs(y_e[rows]))),
                "turn_overshoot_m": over,
            }
        )
    rmse = [g["cross_track_rmse"] for g in legs if g["cross_track_rmse"] is not None]
    over = [g["turn_overshoot_m"] for g in legs if g["turn_overshoot_m"] is not None]
    return {
        "route_completed": bool(k_done.size),
        "route_time_s": float(t[k_done[0]]) if k_done.size else None,
        "legs_reached": int(sum(g["reached"] for g in legs)),
        "leg_cross_track_rmse_mean": float(np.mean(rmse)) if rmse else None,
        "leg_cross_track_rmse_max": float(np.max(rmse)) if rmse else None,
        "turn_overshoot_mean_m": float(np.mean(over)) if over else None,
        "turn_overshoot_max_m": float(np.max(over)) if over else None,
        "legs": legs,
    }

"""What a route's geometry and the thrust limit leave to any follower: an idealised survey.

The survey in formation (``scenario=survey``, docs/model.md "Waypoint routes") asks each
follower to hold its bearing alpha_d relative to the leader's *current* leg. At every leader
switch that reference turns by the turn angle, and the outer follower of a turn has a longer
offset route to run. How fast it can catch up is set by its top speed: under the surge
saturation tau_u_max the CyberShip II reaches ``CyberShip2.steady_surge_speed(tau_u_max)``
(1.63 m/s), against the leader's u_c.

``ideal_survey`` takes every other limitation away. The vessels are points that hold their
routes exactly and turn instantly at the waypoints: no sway, no turning radius, no current, no
acceleration limit. The leader runs its route at u_c and switches legs at its acceptance
circle, or by ``switching`` (``route.leg_ended``, as in the simulation). Follower i runs its offset route
(``route.offset_route``) at any speed in [0, u_max], chosen each control period to close on
its target: the point of its route (near it) nearest to where the rigid formation puts it, the
leader's position plus the nominal vector at alpha_d relative to the leader's current leg.
When that point is behind it, it waits. Its alpha_e is ``geometry.bearing_errors`` and its metrics
are ``formation.survey_metrics``, as for the simulated fleet. So its kept fraction and turn
recoveries are what this geometry allows a follower that is perfect in everything but its top
speed (an idealisation, not a proof of optimality of the speed rule).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from usv_marl.formation import survey_metrics
from usv_marl.geometry import bearing_errors, path_errors
from usv_marl.route import (
    as_waypoints,
    current_leg,
    cut_outer_corners,
    leg_ended,
    offset_route,
    route_duration,
    turn_angles,
)
from usv_marl.vessel import VesselState


def _polyline(points: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Samples of the polyline ``points`` (W, 2) every ``step`` m or closer: (s, xy)."""
    s_all, xy_all, s0 = [], [], 0.0
    for k in range(len(points) - 1):
        a, b = points[k], points[k + 1]
        length = float(np.hypot(*(b - a)))
        n = max(1, math.ceil(length / step))
        f = np.arange(n) / n
        s_all.append(s0 + f * length)
        xy_all.append(a + f[:, None] * (b - a))
        s0 += length
    s_all.append([s0]), xy_all.append(points[-1:])
    return np.concatenate(s_all), np.concatenate(xy_all)


def _at(s: np.ndarray, xy: np.ndarray, q: float) -> np.ndarray:
    """The point at arc length ``q`` of a sampled polyline."""
    q = min(max(q, 0.0), float(s[-1]))
    j = min(int(np.searchsorted(s, q, side="right")) - 1, len(s) - 2)
    f = (q - s[j]) / max(s[j + 1] - s[j], 1e-12)
    return xy[j] + f * (xy[j + 1] - xy[j])


def _state(x, y) -> VesselState:
    x = torch.as_tensor(x, dtype=torch.float64)
    y = torch.as_tensor(y, dtype=torch.float64)
    z = torch.zeros_like(x)
    return VesselState(x, y, z, z, z, z)


def _nearest(s_i: np.ndarray, xy_i: np.ndarray, p: np.ndarray, lo: int, hi: int) -> float:
    """Arc length of the sample lo..hi of a route nearest to the point ``p``."""
    d = ((xy_i[lo:hi] - p) ** 2).sum(-1)
    return float(s_i[lo + int(np.argmin(d))])


def ideal_survey(
    waypoints,
    offsets: list[float],
    alpha_d_deg: list[float],
    u_c: float,
    u_max: float,
    radius: float,
    switching: str = "circle",
    free: bool = False,
    cut: float = 0.0,
    dt: float = 0.05,
    step: float = 0.05,
    window: float = 30.0,
) -> dict:
    """The idealised survey above: ``survey_metrics`` of the run, plus ``series`` (t, the
    leader's xy and each follower's xy and alpha_e in rad) and ``u_max``. The target is looked for within
    ``window`` m of arc length of the follower (not on a parallel leg of the survey). With
    ``cut`` > 0 the followers' routes have their outside corners cut (``route.cut_outer_corners``,
    the simulation's ``scenario.follower_corner_cut``)."""
    wp = as_waypoints(waypoints, dtype=torch.float64)
    lead = _polyline(wp.numpy(), step)
    last = torch.tensor(wp.shape[0] - 2)

    def route(o: float) -> np.ndarray:
        r, n = cut_outer_corners(offset_route(wp, o), torch.tensor(o, dtype=wp.dtype), last, cut)
        return r[: int(n) + 2].numpy()

    routes = [_polyline(route(float(o)), step) for o in offsets]
    alpha_d = torch.tensor([math.radians(a) for a in alpha_d_deg], dtype=torch.float64)
    n_wp = wp.shape[0]
    s_l, leg_l, done = 0.0, 0, False
    s_f = [0.0] * len(offsets)  # every follower starts at its route's start
    xy_free = [r[1][0].copy() for r in routes]
    reach = [abs(o) / max(abs(math.sin(a)), 1e-6) for o, a in zip(offsets, alpha_d.tolist())]
    T = int(math.ceil(2.0 * route_duration(wp.tolist(), u_c) / dt))  # a cap: it stops once done
    rows = {"t": [], "leg": [], "completed": [], "alpha_e": [], "leader": [], "followers": []}
    for k in range(T):
        p_l = _at(*lead, s_l)
        leader = _state(p_l[0], p_l[1])
        legs = current_leg(wp, torch.tensor(leg_l))
        x_e = path_errors(leader, legs.end, legs.gamma_p).x_e
        if not done and leg_ended(leader.x, leader.y, x_e, legs.end, radius, switching):
            if leg_l < n_wp - 2:
                leg_l += 1
            else:
                done = True
        legs = current_leg(wp, torch.tensor(leg_l))
        gamma_p = legs.gamma_p
        alpha_e, xy_f = [], []
        for i, (s_i, xy_i) in enumerate(routes):
            p_f = xy_free[i] if free else _at(s_i, xy_i, s_f[i])
            alpha_e.append(
                float(bearing_errors(leader, _state(p_f[0], p_f[1]), alpha_d[i], gamma_p).alpha_e)
            )
            xy_f.append(p_f)
            # the desired point: the leader's position moved by the formation's nominal
            # vector (at alpha_d relative to the leader's current leg, |offset| / |sin alpha_d|
            # away); the target is the nearest point of the route near the follower
            theta = float(alpha_d[i]) + float(gamma_p)
            p_des = p_l + reach[i] * np.array([math.cos(theta), math.sin(theta)])
            if free:  # straight at it
                gap = p_des - p_f
                dist = float(np.hypot(*gap))
                if dist > 0:
                    xy_free[i] = p_f + gap * (min(dist, u_max * dt) / dist)
                continue
            lo, hi = np.searchsorted(s_i, (s_f[i] - window, s_f[i] + window))
            target = _nearest(s_i, xy_i, p_des, max(lo - 1, 0), min(hi + 1, len(s_i)))
            s_f[i] += min(max(target - s_f[i], 0.0), u_max * dt)
        rows["t"].append(k * dt)
        rows["leg"].append([leg_l] + [0] * len(offsets))
        rows["completed"].append([float(done)] + [0.0] * len(offsets))
        rows["alpha_e"].append(alpha_e)
        rows["leader"].append(p_l)
        rows["followers"].append(xy_f)
        if done:
            break
        s_l += u_c * dt
    s = {k: np.asarray(v, dtype=float) for k, v in rows.items()}
    s["y_e"] = np.zeros((len(s["t"]), 1 + len(offsets)))  # on their routes exactly
    m = survey_metrics(s, dt, turn_angles(wp).numpy())
    return {**m, "u_max": u_max, "series": s}

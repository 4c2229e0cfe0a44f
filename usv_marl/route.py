"""Waypoint routes: polylines of straight legs, and the switch from one leg to the next.

A route is a chain of waypoints p_0, p_1, ..., p_n (NED, m). Leg k runs p_k -> p_k+1 and is a
straight path of the letter's Fig. 2: on it, every guidance law sees exactly the errors
(``geometry.path_errors``) it sees on a single segment, with x_e measured to the leg's end
p_k+1. A single segment is the route of two waypoints.

Switching (Fossen 2011, sec. 10.3.2), checked once per control period after the step:

- ``circle``: leg k ends when the vessel is inside the acceptance circle of radius R around
  p_k+1, (x - x_k+1)^2 + (y - y_k+1)^2 <= R^2;
- ``along_track``: leg k ends when the along-track distance to p_k+1 falls below R, i.e.
  x_e >= -R (it cannot be missed, where a circle can be passed wide of).

On the last leg the same test marks the route as completed instead of switching. Routes of a
batch may have different numbers of legs: they are padded to the same number of waypoints,
and ``last_leg`` (per route) says where each one ends; padded points are never used.

Followers of a formation on a route follow the leader's route offset to starboard by their
``offset`` (``offset_route``: each leg moved along its normal, consecutive legs joined where
the moved lines meet).
"""

from __future__ import annotations

import itertools
import math
from typing import NamedTuple

import torch
from torch import Tensor

from usv_marl.geometry import path_angle
from usv_marl.vessel import wrap_angle

SWITCHING = ("circle", "along_track")


class Legs(NamedTuple):
    """The current leg of every route of a batch: start and end points (..., 2) and the
    path angle gamma_p (...)."""

    start: Tensor
    end: Tensor
    gamma_p: Tensor


def current_leg(waypoints: Tensor, leg: Tensor) -> Legs:
    """Leg ``leg`` (..., long) of routes ``waypoints`` (..., W, 2)."""
    idx = leg[..., None, None].expand(*leg.shape, 1, 2)
    start = waypoints.gather(-2, idx).squeeze(-2)
    end = waypoints.gather(-2, idx + 1).squeeze(-2)
    return Legs(start, end, path_angle(start, end))


def leg_ended(
    x: Tensor, y: Tensor, x_e: Tensor, end: Tensor, radius: float, switching: str
) -> Tensor:
    """Whether a vessel at (x, y), with along-track error x_e to its leg's end point ``end``,
    has finished the leg (the switching rule above)."""
    if switching == "circle":
        dx, dy = x - end[..., 0], y - end[..., 1]
        return dx * dx + dy * dy <= radius * radius
    return x_e >= -radius


def advance(leg: Tensor, last_leg: Tensor, ended: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """(new leg, switched, completed): a leg that ended moves to the next one, except the last,
    whose end completes the route."""
    switched = ended & (leg < last_leg)
    return leg + switched.long(), switched, ended & (leg >= last_leg)


# ------------------------------------------------------------------------- building
def corner_wait_factor(
    gamma_f: Tensor, gamma_lead: Tensor, gamma_lead_next: Tensor, tol: float = math.radians(1.0)
) -> Tensor:
    """The factor on an inner follower's u_d after it has turned its corner ahead of the
    leader (``scenario.follower_corner_wait``): max(0, cos(gamma_f - gamma_L)) where its leg's
    course gamma_f is the leader's *next* leg's (within ``tol``) while the leader's current leg
    differs from it (by more than ``tol``), else 1. On the survey's perpendicular legs it is 0:
    the follower waits at its corner, as the idealised follower of usv_marl/formation_bound.py
    does, instead of running on along a leg on which no speed moves its bearing."""
    d_now = wrap_angle(gamma_f - gamma_lead)
    early = (wrap_angle(gamma_f - gamma_lead_next).abs() < tol) & (d_now.abs() > tol)
    return torch.where(early, torch.cos(d_now).clamp(min=0.0), torch.ones_like(d_now))


def check_waypoints(points, radius: float, key: str = "route") -> None:
    """Raise ``ValueError`` (one line naming ``key``) unless ``points`` are >= 2 finite (x, y)
    pairs with no two consecutive ones equal, and 0 < radius <= half the shortest leg."""
    pts = [list(p) for p in points] if points is not None else []
    if len(pts) < 2:
        raise ValueError(
            f"{key}.waypoints: a route needs at least 2 waypoints, got {len(pts)}: {pts}"
        )
    for i, p in enumerate(pts):
        ok = len(p) == 2 and all(isinstance(a, (int, float)) and math.isfinite(float(a)) for a in p)
        if not ok:
            raise ValueError(
                f"{key}.waypoints[{i}]: must be two finite numbers [x, y] (m), got {p}"
            )
    lengths = [math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in itertools.pairwise(pts)]
    for i, n in enumerate(lengths):
        if n < 1e-6:
            raise ValueError(
                f"{key}.waypoints[{i + 1}]: equals waypoint {i} ({pts[i]}): consecutive waypoints must differ"
            )
    if not (isinstance(radius, (int, float)) and math.isfinite(float(radius)) and radius > 0):
        raise ValueError(f"{key}.acceptance_radius: must be a finite number > 0 m, got {radius}")
    if radius > 0.5 * min(lengths):
        raise ValueError(
            f"{key}.acceptance_radius: {radius} m is larger than half the shortest leg "
            f"({min(lengths):.3g} m, leg {lengths.index(min(lengths))})"
        )


def check_offset_routes(points, radius: float, offsets: list, key: str = "followers") -> None:
    """Raise ``ValueError`` (one line naming ``key[i].offset``) unless every follower's route,
    the route through ``points`` moved by its offset (``offset_route``), keeps the direction of
    each leg and is at least 2 R long there."""
    wp = torch.tensor([[float(a) for a in p] for p in points], dtype=torch.float64)
    base = wp[1:] - wp[:-1]
    for i, off in enumerate(offsets):
        d = offset_route(wp, float(off))
        d = d[1:] - d[:-1]
        along = (d * base).sum(-1) / base.norm(dim=-1)  # signed length along the leader's leg
        bad = torch.nonzero(along < 2 * radius)
        if bad.numel():
            k = int(bad[0])
            raise ValueError(
                f"{key}[{i}].offset: {off:g} m leaves leg {k} of its route {float(along[k]):.3g} m long, less than "
                f"twice the acceptance radius ({radius:g} m): use a smaller offset or a wider route"
            )


def as_waypoints(points, device=None, dtype=torch.float32) -> Tensor:
    """Waypoints as a (W, 2) tensor."""
    return torch.as_tensor([[float(a) for a in p] for p in points], device=device, dtype=dtype)


def leg_lengths(waypoints: Tensor) -> Tensor:
    """(..., W - 1) lengths of the legs, m."""
    return (waypoints[..., 1:, :] - waypoints[..., :-1, :]).norm(dim=-1)


def turn_angles(waypoints: Tensor) -> Tensor:
    """(..., W - 2) signed turn at each inner waypoint, rad (> 0: to starboard)."""
    g = path_angle(waypoints[..., :-1, :], waypoints[..., 1:, :])
    return wrap_angle(g[..., 1:] - g[..., :-1])


def offset_route(waypoints: Tensor, offset: Tensor | float) -> Tensor:
    """The route moved ``offset`` m to starboard of every leg (negative: to port): the first
    and last points move along their leg's normal, inner points to where the moved legs meet,
    p_k + offset (n_k-1 + n_k) / (1 + n_k-1 . n_k). Turns of 180 deg have no such point."""
    g = path_angle(waypoints[..., :-1, :], waypoints[..., 1:, :])
    n = torch.stack((-torch.sin(g), torch.cos(g)), dim=-1)  # (..., W-1, 2) starboard normals
    off = torch.as_tensor(offset, dtype=waypoints.dtype, device=waypoints.device)[..., None, None]
    first, last = n[..., :1, :], n[..., -1:, :]
    a, b = n[..., :-1, :], n[..., 1:, :]
    inner = (a + b) / (1.0 + (a * b).sum(-1, keepdim=True)).clamp_min(1e-6)
    return waypoints + off * torch.cat((first, inner, last), dim=-2)


def cut_outer_corners(
    waypoints: Tensor, offset: Tensor, last_leg: Tensor, cut: float
) -> tuple[Tensor, Tensor]:
    """A follower's route (``waypoints`` (..., W, 2), its offset route) with every corner on the
    outside of a turn cut by a chord: p_k is replaced by p_k - cut u_in and p_k + cut u_out
    (u_in, u_out the unit directions of the legs into and out of it), two 45 deg turns for a
    90 deg one. A corner is on the outside when the follower is offset to port of a turn to
    starboard or the other way round (sign(offset) x turn < 0). ``offset`` (...) and
    ``last_leg`` (...) are the follower's. Returns (waypoints (..., 2 W - 2, 2), last leg (...)):
    the points left unused at the end continue the last leg, as padded routes do."""
    W = waypoints.shape[-2]
    if W < 3 or cut <= 0:
        return waypoints, last_leg
    p_in, p, p_out = waypoints[..., :-2, :], waypoints[..., 1:-1, :], waypoints[..., 2:, :]
    u_in = p - p_in
    u_in = u_in / u_in.norm(dim=-1, keepdim=True)
    u_out = p_out - p
    u_out = u_out / u_out.norm(dim=-1, keepdim=True)
    turn = turn_angles(waypoints)  # (..., W - 2), > 0: to starboard
    k = torch.arange(1, W - 1, device=waypoints.device)
    real = k <= last_leg[..., None]  # corners of the route, not of its padding
    outer = real & (turn.abs() > 1e-3) & (turn * offset[..., None] < 0)
    a = torch.where(outer[..., None], p - cut * u_in, p)
    b = p + cut * u_out
    # p_0, a_1, b_1, ..., a_W-2, b_W-2, p_W-1; a b_k is kept where its corner is cut
    mid = torch.stack((a, b), dim=-2).flatten(-3, -2)
    pts = torch.cat((waypoints[..., :1, :], mid, waypoints[..., -1:, :]), dim=-2)
    keep = torch.ones(pts.shape[:-1], dtype=torch.bool, device=pts.device)
    keep[..., 2:-1:2] = outer
    count = keep.sum(-1, keepdim=True)  # (..., 1)
    order = torch.argsort((~keep).to(torch.int8), dim=-1, stable=True)
    pts = pts.gather(-2, order[..., None].expand(*order.shape, 2))
    j = torch.arange(pts.shape[-2], device=pts.device)
    last = pts.gather(-2, (count - 1)[..., None].expand(*count.shape, 2))
    prev = pts.gather(-2, (count - 2)[..., None].expand(*count.shape, 2))
    beyond = (j - count + 1).clamp_min(0).to(pts.dtype)[..., None]  # steps past the last point
    pts = torch.where((j >= count)[..., None], last + beyond * (last - prev), pts)
    return pts, last_leg + outer.sum(-1)


def check_cut_routes(points, radius: float, offsets: list, cut: float, key: str) -> None:
    """Raise ``ValueError`` (one line naming ``key``) unless every leg of every follower's cut
    route (``cut_outer_corners`` of its offset route) is at least 2 R long."""
    wp = as_waypoints(points, dtype=torch.float64)
    last = torch.tensor(wp.shape[0] - 2)
    for i, off in enumerate(offsets):
        r, n = cut_outer_corners(
            offset_route(wp, float(off)), torch.tensor(float(off), dtype=torch.float64), last, cut
        )
        lengths = leg_lengths(r[: int(n) + 2])
        k = int(lengths.argmin())
        if float(lengths[k]) < 2 * radius:
            raise ValueError(
                f"{key}: {cut:g} m leaves leg {k} of follower {i}'s route {float(lengths[k]):.3g} m long, "
                f"less than twice the acceptance radius ({radius:g} m): use a smaller cut"
            )


def lawnmower(
    legs: int, length: float, spacing: float, start=(0.0, 0.0), first_turn: float = 1.0
) -> list[list[float]]:
    """Waypoints of a survey: ``legs`` parallel legs of ``length`` m, the first one north from
    ``start``, ``spacing`` m apart, joined by crossing legs; the first turn is to starboard
    (east) for ``first_turn`` = 1, to port for -1."""
    x0, y0 = (float(a) for a in start)
    out = [[x0, y0]]
    for k in range(legs):
        y = y0 + first_turn * spacing * k
        far = x0 + length if k % 2 == 0 else x0
        if k > 0:
            out.append([x0 if k % 2 == 0 else x0 + length, y])
        out.append([far, y])
    return out


def route_length(points) -> float:
    """Length of the route through ``points`` ([[x, y], ...]), m."""
    return float(sum(math.hypot(b[0] - a[0], b[1] - a[1]) for a, b in itertools.pairwise(points)))


def route_duration(points, speed: float) -> float:
    """A run long enough for the route at ``speed``: 1.2 x its length / speed + 30 s (the
    approach from the start pose and the turns), rounded up to whole seconds."""
    return float(math.ceil(1.2 * route_length(points) / float(speed) + 30.0))


def random_routes(
    generator: torch.Generator,
    n: int,
    legs=(2, 6),
    max_turn_deg: float = 150.0,
    leg_length=(30.0, 150.0),
) -> tuple[Tensor, Tensor]:
    """``n`` random routes from the origin (float64, on the CPU): the number of legs uniform
    in [legs[0], legs[1]], the first leg's direction uniform in [-180, 180) deg, each turn
    uniform in [-max_turn_deg, max_turn_deg] deg and each leg's length uniform in
    ``leg_length`` m. Returns (waypoints (n, legs[1] + 1, 2), last_leg (n,)); routes with
    fewer legs are padded by continuing their last leg (never reached)."""
    lo, hi = int(legs[0]), int(legs[1])
    count = torch.randint(lo, hi + 1, (n,), generator=generator)
    heading0 = (2 * torch.rand(n, generator=generator, dtype=torch.float64) - 1) * math.pi
    turns = (
        2 * torch.rand(n, hi - 1, generator=generator, dtype=torch.float64) - 1
    ) * math.radians(max_turn_deg)
    lengths = leg_length[0] + (leg_length[1] - leg_length[0]) * torch.rand(
        n, hi, generator=generator, dtype=torch.float64
    )
    k = torch.arange(hi)
    beyond = k[None, :] >= count[:, None]  # padded legs continue straight on
    turns = torch.where(beyond[:, 1:], torch.zeros_like(turns), turns)
    heading = heading0[:, None] + torch.cat(
        (torch.zeros(n, 1, dtype=torch.float64), turns.cumsum(1)), dim=1
    )
    steps = lengths[..., None] * torch.stack((torch.cos(heading), torch.sin(heading)), -1)
    wp = torch.cat((torch.zeros(n, 1, 2, dtype=torch.float64), steps.cumsum(1)), dim=1)
    return wp, count - 1

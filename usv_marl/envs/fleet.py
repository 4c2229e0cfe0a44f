"""Batched task logic shared by the PettingZoo and the TorchRL environments.

``FleetTask`` holds ``E`` independent episodes of one leader and ``N`` followers, i.e. one
``FleetCore`` of batch shape ``(E, 1 + N)`` (agent 0 is the leader), and everything the
tasks add on top of the physics: paths, observations, rewards, termination, the leader's
speed profile, the heading policy of the formation task, follower slots and agents
leaving. Both environments are thin adapters over it (PettingZoo: E = 1 plus dict
conversion; TorchRL: E = num_envs), so they agree by construction.

No equation lives here: errors come from ``usv_marl.geometry``, rewards from
``usv_marl.rewards``, guidance laws from ``usv_marl.guidance`` and the closed loop
(controller, saturation, disturbance, integration) from ``usv_marl.core``.

Tasks (see docs/envs.md):

- ``path_following``: every agent (leader and followers) commands its own yaw rate
  r_d (rad/s) and follows its own straight path at the scenario speed;
  observation X_PF = [psi_e, psi_e_dot, y_e, y_e_dot, x_e, x_e_dot], reward r_PF
  (``pf_integral=True`` appends y_int, a banded leaky integral of y_e: not in the letter).
- ``formation``: followers command their surge speed u_d (m/s); observation
  X_F = [alpha_e, alpha_e_dot], reward r_F. Every vehicle's heading comes from a
  path-following ``heading_policy``. The leader is scripted (speed profile u_c(t));
  it is still an agent of the env (observation X_PF, reward r_PF for logging) but its
  action is ignored unless ``leader_controlled=True``.

Either task runs on straight paths (the default) or on waypoint routes (``route``,
``random_route``; ``usv_marl.route``): observations and rewards are then those of each
vehicle's current leg, and alpha_d is relative to the leader's current leg.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import torch
from torch import Tensor

from usv_marl.compilation import Compiled, Traced
from usv_marl.config import (
    FOLLOWER_DEFAULTS,
    TASKS,
    ControllerConfig,
    DisturbanceConfig,
    GuidanceConfig,
    SimConfig,
    UncertaintyConfig,
    VesselConfig,
    check_followers,
)
from usv_marl.core import all_finite, make_core
from usv_marl.disturbance import gain_range_error
from usv_marl.geometry import (
    PF_OBSERVATION,
    PF_OBSERVATION_INTEGRAL,
    BearingErrors,
    bearing_errors,
    los_course,
    offset_path,
    path_angle,
    path_errors,
    pf_integral_step,
    pf_observation,
    slot_damping_gain,
)
from usv_marl.guidance import (
    GUIDANCE_LAWS,
    init_guidance_state,
    make_guidance,
    reset_guidance_state,
)
from usv_marl.rewards import (
    DEG,
    F_REWARD_PARTS,
    PF_REWARD_BASIS,
    PF_REWARD_PARTS,
    PFRewardParams,
    formation_reward,
    formation_speed_command,
    pf_reward,
    sigma_y_error,
)
from usv_marl.route import (
    SWITCHING,
    Legs,
    advance,
    check_cut_routes,
    check_offset_routes,
    check_waypoints,
    corner_wait_factor,
    current_leg,
    cut_outer_corners,
    leg_ended,
    offset_route,
    random_routes,
)
from usv_marl.station_keeping import (
    StationKeeping,
    force_residual,
    hold_commands,
    observe_force,
    waiting_weight,
)
from usv_marl.vessel import VesselState, wrap_angle

F_OBS_NAMES = ("alpha_e", "alpha_e_dot")
# alpha_e in degrees; r_d: the yaw-rate command of the step that led to this state (0 at an
# episode's start), the r_d_k-1 of the next step's rate penalty
INFO_KEYS = ("y_e", "alpha_e", "tau_u", "tau_r", "t", "r_d")
_PARTS_WIDTH = len(PF_REWARD_PARTS) + len(PF_REWARD_BASIS)  # the columns of Out.reward_parts
INF = math.inf
# Observation bounds (documented in docs/envs.md): angles are wrapped, the rest unbounded.
PF_OBS_LOW = (-math.pi, -INF, -INF, -INF, -INF, -INF)
PF_OBS_HIGH = (math.pi, INF, INF, INF, INF, INF)
# with pf_integral, y_int (unbounded) is the seventh input
PF_INT_OBS_LOW = PF_OBS_LOW + (-INF,)
PF_INT_OBS_HIGH = PF_OBS_HIGH + (INF,)
F_OBS_LOW = (-math.pi, -INF)
F_OBS_HIGH = (math.pi, INF)


# The envs' own ``sim`` defaults, under the keys of ``sim=`` a user leaves out: the whole step is
# one compiled graph (docs/envs.md "Throughput"; ``sim={"compile": False}`` runs it eagerly). A
# SimConfig passed whole (as training and evaluation pass theirs, from conf/sim) is used as is.
ENV_SIM_DEFAULTS = {"compile": True}


def default_followers(n: int) -> list[dict]:
    """Default follower slots. Follower i is on side s = +1 (starboard) for even i and
    -1 (port) for odd i, in rank k = i // 2 + 1: offset = 10 k s metres, alpha_d = 90 s
    degrees (abeam of the leader), start_along = 10 s metres (starboard followers start
    ahead of their slot, port followers behind). n = 2 gives the two-follower default
    {10, 90, 10}, {-10, -90, -10}."""
    out = []
    for i in range(n):
        s = 1.0 if i % 2 == 0 else -1.0
        k = i // 2 + 1
        out.append({"offset": 10.0 * k * s, "alpha_d_deg": 90.0 * s, "start_along": 10.0 * s})
    return out


@dataclass
class FleetConfig:
    """Every knob of the environments; ``parallel_env(**overrides)`` sets these."""

    task: str = "path_following"
    num_followers: int = 2
    max_steps: int = 600  # truncation, steps of sim.dt
    path_start: tuple = (0.0, 0.0)  # leader path, m (NED)
    path_end: tuple = (100.0, 0.0)
    speed: float = 1.0  # PF: u_d of every vehicle; formation: leader's u_c, m/s
    speed_burst: dict | None = None  # formation leader: {"start": s, "end": s, "speed": m/s}
    # [{"offset", "alpha_d_deg", "start_along"}], None: default_followers
    followers: list | None = None
    initial_y_e: float | None = None  # initial cross-track offset, m; None: -10 (PF), 0 (formation)
    initial_psi_deg: float = 0.0  # initial heading relative to the path angle, deg
    initial_u: float | None = None  # initial surge speed, m/s; None: 0
    corridor: float = 50.0  # |y_e| beyond which the episode terminates, m
    r_max: float = 0.5  # PF action bound |r_d|, rad/s
    u_max: float = 2.0  # formation action bound, u_d in [0, u_max] m/s
    lambda_x: float = 1.0  # r_PF parameters (source task: 1, 1, 0)
    lambda_y: float = 1.0
    c: float = 0.0
    sigma_y: float = 1.0  # m, the width of r_ye (the letter's: 1 m)
    pf_integral: bool = False  # X_PF gets a seventh input, y_int, a banded leaky integral of y_e (not in the letter)
    # formation headings: a guidance law name, or callable(PathErrors[, y_int]) -> r_d
    heading_policy: Any = "los"
    guidance: Any = None  # GuidanceConfig (or dict) of the named heading law
    leader_controlled: bool = False  # formation: the leader's action sets its u_d
    potential_field: bool = False  # formation: u_d = u_c + zeta_u(alpha_e) where |alpha_e| < 1 deg
    # formation, with potential_field: inside the band eq. (5) also subtracts the follower's
    # along-track speed relative to the leader, read from its bearing rate,
    # (rho_d / |sin alpha_d|) alpha_e_dot (not in the letter; docs/model.md, "A damped eq. (5)")
    potential_damping: bool = False
    faults: list = field(default_factory=list)  # [{"agent": "follower_1", "t": 10.0}]
    action_out_of_bounds: str = "raise"  # raise | clip
    # per-episode randomisation (None = off); draws are seeded by reset(seed=...)
    random_speed: tuple | None = None  # (lo, hi) m/s
    random_y_e: tuple | None = None  # (lo, hi) m, added to initial_y_e
    random_psi_deg: tuple | None = None  # (lo, hi) deg, added to initial_psi_deg
    random_path_angle_deg: tuple | None = None  # (lo, hi) deg, rotates the whole scenario
    random_time_offset: tuple | None = None  # (lo, hi) s, phase of omega(t)
    # (lo, hi), a factor k_w on omega(t)'s amplitude per episode, shared by its vessels (not in
    # the letter; docs/envs.md); None: k_w = 1
    random_disturbance_scale: tuple | None = None
    # (lo, hi) m, added to each follower's start_along (formation)
    random_start_along: tuple | None = None
    # (lo, hi) m, length of the path: x_e starts at -L (path following)
    random_path_length: tuple | None = None
    # (lo, hi) s, path following: each episode holds u_d = 0 for a delay drawn in it, then its
    # speed, so that the vessel first lies at rest in the current (as a formation follower waits
    # for its slot); None: u_d from the start
    random_start_delay: tuple | None = None
    # waypoint routes (usv_marl/route.py, docs/envs.md): the leader's route replaces path_start -> path_end, and
    # every other vehicle follows it moved by its slot's offset
    route: list | None = None  # [[x, y], ...] (NED, m), at least 2 waypoints
    # R, m: a leg ends inside the circle of radius R around its end (or x_e >= -R)
    acceptance_radius: float = 5.0
    switching: str = "circle"  # circle | along_track
    # formation on a fixed route: each follower's corners on the outside of a turn are cut by a
    # chord from this far (m) before to this far after them (route.cut_outer_corners); 0: off
    follower_corner_cut: float = 0.0
    # a random route per episode: {"legs": [lo, hi], "max_turn_deg": deg, "leg_length": [lo, hi] m}
    # (path following: every vehicle draws its own; formation: the leader's, the followers offset from it)
    random_route: dict | None = None
    # formation on a route: the leader's speed u_c near each turn,
    # {"speed": m/s, "before": m, "after": m} (within `before` m of the end of a leg that is not
    # the last, and `after` m of the start of one that is not the first)
    turn_speed: dict | None = None
    # formation on a route: each follower's u_d is capped at "speed" near each turn of its own
    # route, {"speed": m/s, "before": m, "after": m} (the window of turn_speed, on its own legs)
    follower_turn_speed: dict | None = None
    # formation on a route: each follower's speed correction is projected on its own leg,
    # u_d = u_c + (u_d' - u_c) cos(gamma_f - gamma_L) where its leg and the leader's differ
    follower_speed_projection: bool = False
    # formation: below this surge speed (m/s) each vessel's heading command blends into plain
    # LOS, r_d = w r_law + (1 - w) sat(k_psi wrap(psi_d - psi)), psi_d = gamma_p - atan(y_e /
    # Delta), w = clamp(u / it, 0, 1): LOS is defined at rest, where the course over ground is
    # the drift's (docs/model.md, "Formation headings at low speed"); None: off
    heading_hold_speed: float | None = None
    # formation: a follower waiting at rest keeps station against the disturbance, bow or stern
    # into an observed force (usv_marl/station_keeping.py, docs/model.md "Station keeping while
    # a follower waits"): {"speed", "time_constant", "min_force", "cross_track_gain",
    # "max_surge"}; None: off
    follower_station_keeping: dict | None = None
    # formation on a route: a follower that has turned its corner ahead of the leader, onto the
    # leader's next leg's course, scales its u_d by max(0, cos(gamma_f - gamma_L)) until the
    # leader switches (route.corner_wait_factor)
    follower_corner_wait: bool = False
    # SimConfig or dict; keys left out take ENV_SIM_DEFAULTS, then SimConfig's defaults
    sim: Any = None
    vessel: Any = None  # VesselConfig or dict
    controller: Any = None  # ControllerConfig or dict
    disturbance: Any = True  # bool, DisturbanceConfig or dict
    uncertainty: Any = True  # bool, UncertaintyConfig or dict

    @classmethod
    def from_options(cls, **options) -> FleetConfig:
        """The config of an env built with keyword ``options``; a name that is not a field
        fails with one line that lists the known ones (both envs build their config here)."""
        known = cls.__dataclass_fields__
        unknown = set(options) - set(known)
        if unknown:
            raise TypeError(
                f"unknown option(s) {sorted(unknown)} (known: {', '.join(sorted(known))})"
            )
        return cls(**options)

    def __post_init__(self) -> None:
        if self.task not in TASKS:
            raise ValueError(f"unknown task {self.task!r} (known: {', '.join(TASKS)})")
        if int(self.num_followers) < 0:
            raise ValueError(f"num_followers must be >= 0, got {self.num_followers}")
        self.num_followers = int(self.num_followers)
        if self.followers is None:
            self.followers = default_followers(self.num_followers)
        if len(self.followers) != self.num_followers:
            raise ValueError(
                f"followers lists {len(self.followers)} slots for num_followers={self.num_followers}"
            )
        check_followers(self.followers, "followers")
        self.sim = _as(self.sim, SimConfig, ENV_SIM_DEFAULTS)
        self.vessel = _as(self.vessel, VesselConfig)
        self.controller = _as(self.controller, ControllerConfig)
        self.guidance = _as(self.guidance, GuidanceConfig)
        self.disturbance = _flag(self.disturbance, DisturbanceConfig)
        self.uncertainty = _flag(self.uncertainty, UncertaintyConfig)
        if self.action_out_of_bounds not in ("raise", "clip"):
            raise ValueError(
                f"action_out_of_bounds must be 'raise' or 'clip', got {self.action_out_of_bounds!r}"
            )
        if isinstance(self.heading_policy, str) and self.heading_policy not in GUIDANCE_LAWS:
            raise ValueError(
                f"unknown heading_policy {self.heading_policy!r} (known: {', '.join(GUIDANCE_LAWS)} or a callable)"
            )
        if self.max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {self.max_steps}")
        if self.switching not in SWITCHING:
            raise ValueError(
                f"switching must be one of {', '.join(SWITCHING)}, got {self.switching!r}"
            )
        if self.route is not None:
            check_waypoints(self.route, float(self.acceptance_radius), "route")
            check_offset_routes(
                self.route,
                float(self.acceptance_radius),
                [float(f.get("offset", 0.0)) for f in self.followers],
            )
            if self.random_route is not None:
                raise ValueError("route and random_route: set one of them, not both")
        cut = self.follower_corner_cut
        if not (isinstance(cut, (int, float)) and math.isfinite(float(cut)) and cut >= 0):
            raise ValueError(f"follower_corner_cut must be a finite number >= 0 m, got {cut}")
        self.follower_corner_cut = float(cut)
        if cut > 0:
            if self.route is None:
                raise ValueError(
                    "follower_corner_cut: cuts the corners of a fixed route (route), not of random_route or a path"
                )
            check_cut_routes(
                self.route,
                float(self.acceptance_radius),
                [float(f.get("offset", 0.0)) for f in self.followers],
                float(cut),
                "follower_corner_cut",
            )
        if self.random_start_delay is not None:
            d = tuple(float(v) for v in self.random_start_delay)
            if self.task != "path_following" or len(d) != 2 or not 0.0 <= d[0] <= d[1]:
                raise ValueError(
                    "random_start_delay: (low, high) s with 0 <= low <= high, for the "
                    f"path-following task, got {self.random_start_delay!r} ({self.task})"
                )
            self.random_start_delay = d
        if self.random_disturbance_scale is not None:
            if (bad_gain := gain_range_error(self.random_disturbance_scale)) is not None:
                raise ValueError(f"random_disturbance_scale: {bad_gain}")
            self.random_disturbance_scale = tuple(float(v) for v in self.random_disturbance_scale)
        if self.heading_hold_speed is not None:
            h = float(self.heading_hold_speed)
            if not (math.isfinite(h) and h > 0) or self.task != "formation":
                raise ValueError(
                    "heading_hold_speed: a surge speed > 0 m/s (or None), for the formation "
                    f"task, got {self.heading_hold_speed!r} ({self.task})"
                )
            self.heading_hold_speed = h
        if not isinstance(self.potential_damping, bool) or (
            self.potential_damping and not (self.task == "formation" and self.potential_field)
        ):
            raise ValueError(
                "potential_damping: true or false, true only for the formation task with "
                f"potential_field, got {self.potential_damping!r} ({self.task}, "
                f"potential_field={self.potential_field!r})"
            )
        if not isinstance(self.follower_speed_projection, bool):
            raise ValueError(
                f"follower_speed_projection must be true or false, got {self.follower_speed_projection!r}"
            )
        for name in ("turn_speed", "follower_turn_speed"):
            ts = getattr(self, name)
            if ts is None:
                continue
            ts = dict(ts)
            if set(ts) != {"speed", "before", "after"} or any(
                not float(v) >= 0 for v in ts.values()
            ):
                raise ValueError(f"{name} must be {{speed, before, after}}, each >= 0, got {ts}")
            setattr(self, name, {k: float(v) for k, v in ts.items()})
        # the route options act on the formation task's routes only: elsewhere they would be
        # silently ignored
        routed = self.route is not None or self.random_route is not None
        if not isinstance(self.follower_corner_wait, bool):
            raise ValueError(
                f"follower_corner_wait must be true or false, got {self.follower_corner_wait!r}"
            )
        if self.follower_station_keeping is not None:
            sk = dict(self.follower_station_keeping)
            if set(sk) != set(StationKeeping._fields) or any(
                not (math.isfinite(float(v)) and float(v) > 0) for v in sk.values()
            ):
                raise ValueError(
                    f"follower_station_keeping must be {{{', '.join(StationKeeping._fields)}}}, "
                    f"each finite and > 0, got {sk}"
                )
            if self.task != "formation":
                raise ValueError("follower_station_keeping: acts on the formation task")
            if not float(sk["speed"]) > float(sk["max_surge"]):
                raise ValueError(
                    "follower_station_keeping: speed must exceed max_surge (a vessel at its own "
                    f"hold surge still waits), got {sk['speed']} and {sk['max_surge']}"
                )
            self.follower_station_keeping = {k: float(v) for k, v in sk.items()}
        for name in (
            "turn_speed",
            "follower_turn_speed",
            "follower_speed_projection",
            "follower_corner_wait",
        ):
            if getattr(self, name) not in (None, False) and not (
                self.task == "formation" and routed
            ):
                raise ValueError(
                    f"{name}: acts on the formation task on a route (route or random_route)"
                )
        if self.random_route is not None:
            self.random_route = check_random_route(
                self.random_route,
                float(self.acceptance_radius),
                self.task,
                [float(f.get("offset", 0.0)) for f in self.followers],
            )

    @property
    def routed(self) -> bool:
        """Whether vehicles follow waypoint routes (``route`` or ``random_route``), not one segment."""
        return self.route is not None or self.random_route is not None

    @property
    def agents(self) -> list[str]:
        return ["leader_0"] + [f"follower_{i}" for i in range(self.num_followers)]

    def agent_index(self, name: str) -> int:
        names = self.agents
        if name not in names:
            raise ValueError(f"unknown agent {name!r} (known: {', '.join(names)})")
        return names.index(name)

    @property
    def action_bounds(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """((leader low, high), (follower low, high))."""
        if self.task == "path_following":
            b = (-float(self.r_max), float(self.r_max))
            return b, b
        return (0.0, float(self.u_max)), (0.0, float(self.u_max))


RANDOM_ROUTE_KEYS = {"legs": (2, 6), "max_turn_deg": 150.0, "leg_length": (30.0, 150.0)}


def check_random_route(rr: dict, radius: float, task: str, offsets: list) -> dict:
    """``random_route`` with its defaults filled in, or one line naming what is wrong."""
    unknown = set(rr) - set(RANDOM_ROUTE_KEYS)
    if unknown:
        raise ValueError(
            f"random_route: unknown keys {sorted(unknown)} (known: {', '.join(RANDOM_ROUTE_KEYS)})"
        )
    out = {**RANDOM_ROUTE_KEYS, **rr}
    lo, hi = (int(v) for v in out["legs"])
    if not 1 <= lo <= hi:
        raise ValueError(
            f"random_route.legs must be [lo, hi] with 1 <= lo <= hi, got {list(out['legs'])}"
        )
    turn = float(out["max_turn_deg"])
    if not 0 <= turn < 180:
        raise ValueError(f"random_route.max_turn_deg must be in [0, 180) deg, got {turn}")
    l0, l1 = (float(v) for v in out["leg_length"])
    if not 0 < l0 <= l1:
        raise ValueError(
            f"random_route.leg_length must be [lo, hi] m with 0 < lo <= hi, got {list(out['leg_length'])}"
        )
    if radius > 0.5 * l0:
        raise ValueError(
            f"acceptance_radius: {radius} m is larger than half the shortest random leg ({l0} m)"
        )
    if task == "formation" and offsets:
        # an inner follower's leg is shortened by |offset| tan(turn / 2) at each end; keep half of it
        shrink = 2 * max(abs(o) for o in offsets) * math.tan(math.radians(turn) / 2)
        if l0 - shrink < 0.5 * l0:
            raise ValueError(
                f"random_route: with followers {max(abs(o) for o in offsets):g} m off the route, turns up to "
                f"{turn:g} deg need legs of at least {2 * shrink:.3g} m (leg_length starts at {l0:g} m)"
            )
    out["legs"], out["leg_length"] = (lo, hi), (l0, l1)
    return out


def _as(v, cls, defaults: dict | None = None):
    """``v`` as a ``cls``: None and the keys a dict leaves out take ``defaults``, then the
    class's own; an instance (or an omegaconf node: attribute access is all we need) as is."""
    if v is None:
        v = {}
    if isinstance(v, dict):
        return dataclasses.replace(cls(**(defaults or {})), **v)
    return v


def _flag(v, cls):
    if isinstance(v, bool):
        return cls(enabled=v)
    return _as(v, cls)


def _first_leg(waypoints: Tensor) -> tuple[Tensor, Tensor]:
    """(start, end) of every route's first leg, (E, A, 2) each, as contiguous tensors: the
    packaged step checks its inputs' strides (``compilation.Traced``), and views into
    ``waypoints`` would fail that check at every call."""
    return waypoints[:, :, 0].contiguous(), waypoints[:, :, 1].contiguous()


class Scenario(NamedTuple):
    """Per-episode constants, shape (E, A) unless noted."""

    start: Tensor  # (E, A, 2) path start points (of the first leg on a route)
    end: Tensor  # (E, A, 2) path end points (of the first leg)
    gamma_p: Tensor  # path angle (of the first leg; on a single segment all paths are parallel)
    alpha_d: Tensor  # desired bearing, rad (0 for the leader)
    speed: Tensor  # (E,) PF speed / leader u_c
    fault_t: Tensor  # time at which the agent leaves (inf: never)
    u_c_known: Tensor  # (E, A) the common speed each vehicle received at t = 0 (the one exchange)
    waypoints: Tensor  # (E, A, W, 2) every vehicle's route (W = 2: the segment start -> end)
    last_leg: Tensor  # (E, A) long: index of the route's last leg (W - 2 unless padded)
    start_delay: Tensor  # (E,) path following: u_d = 0 before this time, s (random_start_delay)


class Carry(NamedTuple):
    """Task state advanced by one step (besides the core's own state)."""

    gs: Any  # GuidanceState of the heading law (formation)
    r_d_prev: Tensor  # (E, A) last r_d, for r_d_dot
    steps: Tensor  # (E,) steps since reset
    active: Tensor  # (E, A) bool: agent still in the episode
    leave: Tensor  # (E, A) bool: asked to leave at the next step
    y_int: Tensor  # (E, A) banded leaky integral of y_e (geometry.pf_integral_step), 0 at reset
    leg: Tensor  # (E, A) long: the route leg in force
    completed: Tensor  # (E, A) bool: the last leg's end was reached
    f_hat: Tensor  # (E, A, 2) observed disturbance force (north, east), N (station keeping)


class Out(NamedTuple):
    obs_pf: Tensor  # (E, A, 6), (E, A, 7) with pf_integral
    obs_f: Tensor  # (E, A, 2)
    reward: Tensor  # (E, A)
    terminated: Tensor  # (E, A) bool
    truncated: Tensor  # (E, A) bool
    # (E, A, len(INFO_KEYS) + 8): the info (INFO_KEYS), then the reward parts: PF_REWARD_PARTS
    # (the first four, which add up to the reward) and PF_REWARD_BASIS (the same parts with unit
    # weights, which pf_reward_from_basis weights); for a formation follower F_REWARD_PARTS in
    # the first two part columns (the others 0). Stored column by column (each column one
    # contiguous (E, A) plane): the envs' info entries are views of it
    table: Tensor
    # (E, 3) bool: some agent of the episode is done (terminated or truncated), terminated,
    # truncated (the envs' episode-level flags)
    ended: Tensor

    @property
    def info(self) -> Tensor:
        """(E, A, len(INFO_KEYS))"""
        return self.table[..., : len(INFO_KEYS)]

    @property
    def reward_parts(self) -> Tensor:
        """(E, A, 8)"""
        return self.table[..., len(INFO_KEYS) :]


class FleetTask:
    """E episodes of 1 leader + N followers over one FleetCore of batch (E, 1 + N)."""

    def __init__(
        self, cfg: FleetConfig, num_envs: int = 1, device: torch.device | str | None = None
    ):
        self.cfg = cfg
        self.E = int(num_envs)
        self.N = cfg.num_followers
        self.A = 1 + self.N
        sim = cfg.sim
        if device is not None:
            sim = dataclasses.replace(sim, device=str(device))
        # one graph per step: action check, task logic and the core's closed loop
        compile_ = bool(sim.compile)
        self.core = make_core(
            cfg.vessel, cfg.controller, sim, (self.E, self.A), cfg.disturbance, cfg.uncertainty
        )
        self.device = self.core.device
        self.dtype = self.core.dtype
        self.dt = float(self.core.dt)
        self.formation = cfg.task == "formation"
        self.law = (
            make_guidance(dataclasses.replace(cfg.guidance, name=cfg.heading_policy))
            if isinstance(cfg.heading_policy, str)
            else None
        )
        self.heading_fn: Callable | None = (
            None if isinstance(cfg.heading_policy, str) else cfg.heading_policy
        )
        # a heading policy that reads y_int (a PFACN trained with it) says so
        self.heading_integral = bool(getattr(self.heading_fn, "integral", False))
        # y_int is advanced each step
        self.integral = bool(cfg.pf_integral) or self.heading_integral
        if (bad_width := sigma_y_error(cfg.sigma_y)) is not None:
            raise ValueError(f"sigma_y: {bad_width}")
        self.pf_params = PFRewardParams(cfg.lambda_x, cfg.lambda_y, cfg.c, cfg.sigma_y)
        sk = cfg.follower_station_keeping
        self.station_keeping = None if sk is None else StationKeeping(**sk)
        (ll, lh), (fl, fh) = cfg.action_bounds
        self.act_low = self._t([ll] + [fl] * self.N)
        self.act_high = self._t([lh] + [fh] * self.N)
        f = cfg.followers
        f = [{**FOLLOWER_DEFAULTS, **x} for x in f]
        self.offsets = self._t([0.0] + [float(x["offset"]) for x in f])
        # rho_d / |sin alpha_d| of each slot (m per rad): its along-track speed per bearing rate
        self.damping_gain = self._t(
            [0.0] + [slot_damping_gain(float(x["offset"]), float(x["alpha_d_deg"])) for x in f]
        )
        self.alpha_d0 = self._t([0.0] + [math.radians(float(x["alpha_d_deg"])) for x in f])
        along = [0.0] + [float(x["start_along"]) for x in f]
        self.start_along = self._t(along if self.formation else [0.0] * self.A)
        fault_t = [INF] * self.A
        for fl_ in cfg.faults:
            i = cfg.agent_index(fl_["agent"])
            if self.formation and i == 0:
                raise ValueError(
                    "faults: the leader cannot leave in the formation task (only followers)"
                )
            fault_t[i] = min(fault_t[i], float(fl_["t"]))
        self.fault_t0 = self._t(fault_t)
        self.follower_mask = self._t([0.0] + [1.0] * self.N)  # (A,) 1 for every follower
        # (A,) bool: whose action is used (the formation leader's only with leader_controlled)
        self.controlled = torch.ones(self.A, dtype=torch.bool, device=self.device)
        if self.formation and not cfg.leader_controlled:
            self.controlled[0] = False
        self.generator = torch.Generator(device="cpu")
        self.generator.manual_seed(0)
        self.scen: Scenario | None = None
        self.carry: Carry | None = None
        self.out: Out | None = None
        # one graph per step: traced once and called without Dynamo (compilation.Traced); a
        # learned heading policy (a module whose weights may change) stays behind Dynamo's guards
        # (with size_asserts off: the guards already check every input's shape and strides)
        self._step_fn: Callable = self._step_pure
        if compile_ and self.heading_fn is None:
            # what the step closes over: the config (so its package can be kept and loaded
            # by a later process, compilation.Traced), the batch, the device and the dtype
            key = repr((cfg, self.E, str(self.device), self.dtype))
            self._step_fn = Traced(self._step_pure, "sim.compile", key=key)
        elif compile_:
            self._step_fn = Compiled(
                self._step_pure, "sim.compile", dynamic=False, options={"size_asserts": False}
            )

    def _t(self, x) -> Tensor:
        return torch.as_tensor(x, device=self.device, dtype=self.dtype)

    def seed(self, seed: int | None) -> None:
        if seed is None:
            self.generator.seed()
        else:
            self.generator.manual_seed(int(seed))

    # ------------------------------------------------------------------ randomisation
    def _uniform(self, rng, default: float, n: int) -> Tensor:
        """n draws (on CPU, so results do not depend on the device) or the default."""
        if rng is None:
            return torch.full((n,), float(default), dtype=torch.float64)
        lo, hi = float(rng[0]), float(rng[1])
        return lo + (hi - lo) * torch.rand(n, generator=self.generator, dtype=torch.float64)

    # -------------------------------------------------------------------------- reset
    def reset(self, mask: Tensor | None = None, seed: int | None = None) -> Out:
        """Reset every episode (mask None) or those where the (E,) bool mask is set."""
        if seed is not None:
            self.seed(seed)
        cfg, E, A = self.cfg, self.E, self.A
        pf = not self.formation
        y0 = cfg.initial_y_e if cfg.initial_y_e is not None else (-10.0 if pf else 0.0)
        speed = self._uniform(cfg.random_speed, cfg.speed, E)
        dy = self._uniform(cfg.random_y_e, 0.0, E)
        dpsi = self._uniform(cfg.random_psi_deg, 0.0, E)
        rot = self._uniform(cfg.random_path_angle_deg, 0.0, E)
        toff = self._uniform(cfg.random_time_offset, 0.0, E) + float(
            cfg.disturbance.time_offset if hasattr(cfg.disturbance, "time_offset") else 0.0
        )
        cast = lambda a: a.to(device=self.device, dtype=self.dtype)
        speed, dy, dpsi, rot, toff = map(cast, (speed, dy, dpsi, rot, toff))
        # leader path, rotated about its start point by the random path angle
        s0 = self._t(list(cfg.path_start)).expand(E, 2)
        d = (self._t(list(cfg.path_end)) - self._t(list(cfg.path_start))).expand(E, 2)
        if cfg.random_path_length is not None:  # the end point slides along the path: x_e(0) = -L
            d = (
                d
                / d.norm(dim=-1, keepdim=True)
                * cast(self._uniform(cfg.random_path_length, 0.0, E))[:, None]
            )
        th = torch.deg2rad(rot)
        c, s = torch.cos(th), torch.sin(th)
        e0 = s0 + torch.stack((c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1]), dim=-1)
        if cfg.routed:
            waypoints, last_leg = self._routes(th, cast)
            start, end = _first_leg(waypoints)
        else:
            start, end = offset_path(
                s0[:, None, :].expand(E, A, 2),
                e0[:, None, :].expand(E, A, 2),
                self.offsets.expand(E, A),
            )
            waypoints = torch.stack((start, end), dim=2)
            last_leg = torch.zeros((E, A), device=self.device, dtype=torch.long)
        gamma = path_angle(start, end)
        cg, sg = torch.cos(gamma), torch.sin(gamma)
        along = self.start_along.expand(E, A)
        if cfg.random_start_along is not None and self.formation:
            lo, hi = (float(v) for v in cfg.random_start_along)
            d_al = lo + (hi - lo) * torch.rand(
                (E, A), generator=self.generator, dtype=torch.float64
            )
            d_al[:, 0] = 0.0  # the leader starts at its path's start
            along = along + cast(d_al)
        delay = cast(self._uniform(cfg.random_start_delay, 0.0, E))
        # drawn last, so that the other draws do not move when it is switched on
        k_w = cast(self._uniform(cfg.random_disturbance_scale, 1.0, E))
        y_e0 = y0 + dy[:, None]
        x = start[..., 0] + along * cg - y_e0 * sg
        y = start[..., 1] + along * sg + y_e0 * cg
        psi = gamma + torch.deg2rad(cfg.initial_psi_deg + dpsi)[:, None]
        u = float(cfg.initial_u) if cfg.initial_u is not None else 0.0
        # u_c reaches every follower once, at t = 0 (Wi-Fi or acoustic link): the only exchange
        scen = Scenario(
            start,
            end,
            gamma,
            self.alpha_d0.expand(E, A).clone(),
            speed,
            self.fault_t0.expand(E, A).clone(),
            speed[:, None].expand(E, A).clone(),
            waypoints,
            last_leg,
            delay,
        )
        exchanged = torch.zeros((E, A), dtype=torch.long, device=self.device)
        if self.formation:
            exchanged[:, 1:] = 1
        if not hasattr(self, "communication_events") or mask is None:
            self.communication_events = exchanged
        else:
            self.communication_events = self.communication_events + exchanged * mask.to(
                self.device
            ).reshape(E, 1)
        carry0 = self._fresh_carry()
        if mask is None or self.scen is None:
            self.core.reset(
                x, y, psi, u, 0.0, 0.0, time_offset=toff[:, None], disturbance_gain=k_w[:, None]
            )
            self.scen, self.carry = scen, carry0
        else:
            m = mask.to(self.device).reshape(E)
            ma = m[:, None].expand(E, A)
            self.core.reset(
                x,
                y,
                psi,
                u,
                0.0,
                0.0,
                mask=ma,
                time_offset=toff[:, None],
                disturbance_gain=k_w[:, None],
            )
            self.scen = _where(m, scen, self.scen)
            self.carry = Carry(
                reset_guidance_state(self.carry.gs, ma),
                torch.where(ma, carry0.r_d_prev, self.carry.r_d_prev),
                torch.where(m, carry0.steps, self.carry.steps),
                self.carry.active | ma,
                self.carry.leave & ~ma,
                torch.where(ma, carry0.y_int, self.carry.y_int),
                torch.where(ma, carry0.leg, self.carry.leg),
                self.carry.completed & ~ma,
                torch.where(ma[..., None], carry0.f_hat, self.carry.f_hat),
            )
        out = self._first_out()
        if mask is None or self.out is None:
            self.out = out
        else:
            self.out = _where(mask.to(self.device).reshape(E), out, self.out)
        self._relayout()
        return self.out

    def reset_to(
        self,
        pose: tuple,
        waypoints: Tensor,
        last_leg: Tensor | int,
        speed: Tensor | float,
        velocity: tuple = (0.0, 0.0, 0.0),
        time_offset: Tensor | float = 0.0,
    ) -> Out:
        """Start every episode from given conditions instead of drawing them from the config
        (evaluation runs many given episodes as one batch this way, ``usv_marl.rollout``).

        ``pose`` = (x, y, psi [rad]) and ``velocity`` = (u, v, r), each broadcastable to
        (E, A); ``waypoints`` every vehicle's route, broadcastable to (E, A, W, 2) (W = 2: a
        path), with ``last_leg`` (E, A) the index of its last leg (W - 2 unless padded);
        ``speed`` (E,) the scenario speed; ``time_offset`` (E, A) the phase of omega(t), s.
        The config's paths, slots and random draws are not used; the episode RNG is left as it
        is. On a task whose config has no route (``routed`` false) a vehicle's first leg is its
        whole path: it never switches legs."""
        E, A = self.E, self.A
        full = lambda a, shape: self._t(a).expand(shape).clone()
        waypoints = full(waypoints, (E, A, *self._t(waypoints).shape[-2:]))
        start, end = _first_leg(waypoints)
        speed = full(speed, (E,))
        self.scen = Scenario(
            start,
            end,
            path_angle(start, end),
            self.alpha_d0.expand(E, A).clone(),
            speed,
            self.fault_t0.expand(E, A).clone(),
            speed[:, None].expand(E, A).clone(),
            waypoints,
            torch.as_tensor(last_leg, device=self.device, dtype=torch.long).expand(E, A).clone(),
            torch.zeros_like(speed),
        )
        self.communication_events = torch.zeros((E, A), dtype=torch.long, device=self.device)
        self.core.reset(*pose, *velocity, time_offset=time_offset)
        self.carry = self._fresh_carry()
        self.out = self._first_out()
        self._relayout()
        return self.out

    def _fresh_carry(self) -> Carry:
        """The task state of every episode at its start."""
        E, A, dev = self.E, self.A, self.device
        return Carry(
            init_guidance_state((E, A), dev, self.dtype),
            torch.zeros((E, A), device=dev, dtype=self.dtype),
            torch.zeros((E,), device=dev, dtype=torch.long),
            torch.ones((E, A), device=dev, dtype=torch.bool),
            torch.zeros((E, A), device=dev, dtype=torch.bool),
            torch.zeros((E, A), device=dev, dtype=self.dtype),
            torch.zeros((E, A), device=dev, dtype=torch.long),
            torch.zeros((E, A), device=dev, dtype=torch.bool),
            torch.zeros((E, A, 2), device=dev, dtype=self.dtype),
        )

    def _first_out(self) -> Out:
        """The outputs at the start of an episode: the observations of the current state, no
        reward and no done."""
        out, _, _ = self._observe(
            self.core.state,
            self.scen,
            self.legs(),
            self.carry.active,
            None,
            self.core.t,
            self.carry.y_int,
        )
        zero_b = torch.zeros((self.E, self.A), device=self.device, dtype=torch.bool)
        return out._replace(
            reward=torch.zeros_like(out.reward), terminated=zero_b, truncated=zero_b
        )

    def _routes(self, th: Tensor, cast) -> tuple[Tensor, Tensor]:
        """(waypoints (E, A, W, 2), last leg (E, A)) of a routed task: the leader's route
        (``route``, turned by the random path angle th about its first waypoint, or a
        ``random_route`` draw from ``path_start``), moved by each vehicle's offset; in path
        following with ``random_route`` every vehicle draws a route of its own."""
        cfg, E, A = self.cfg, self.E, self.A
        if cfg.route is not None:
            base = self._t([[float(a) for a in p] for p in cfg.route])
            rel = (base - base[0]).expand(E, *base.shape)
            p0 = base[0].expand(E, 2)
            last = torch.full((E, A), base.shape[0] - 2, device=self.device, dtype=torch.long)
        else:
            rr = cfg.random_route
            n = E * (A if not self.formation else 1)
            wp, last = random_routes(
                self.generator, n, rr["legs"], rr["max_turn_deg"], rr["leg_length"]
            )
            rel = cast(wp)
            p0 = self._t(list(cfg.path_start)).expand(n, 2)
            last = last.to(self.device).reshape(E, -1).expand(E, A)
            th = th.repeat_interleave(n // E)
        c, s = torch.cos(th)[:, None], torch.sin(th)[:, None]
        rot = torch.stack(
            (c * rel[..., 0] - s * rel[..., 1], s * rel[..., 0] + c * rel[..., 1]), dim=-1
        )
        lead = p0[:, None, :] + rot  # (n, W, 2)
        # own routes, moved off each other like parallel paths
        if cfg.route is None and not self.formation:
            lead = lead.reshape(E, A, *lead.shape[1:])
            g = path_angle(lead[:, :, 0], lead[:, :, 1])
            n_ = torch.stack((-torch.sin(g), torch.cos(g)), dim=-1)
            return lead + (self.offsets[None, :, None] * n_)[:, :, None, :], last
        routes = offset_route(
            lead[:, None].expand(E, A, *lead.shape[1:]), self.offsets.expand(E, A)
        )
        # the leader (offset 0) has no outer corners and keeps its own
        return cut_outer_corners(routes, self.offsets.expand(E, A), last, cfg.follower_corner_cut)

    def legs(self) -> Legs:
        """Every vehicle's leg in force now, (E, A) (its one segment when the task has no
        routes): what its observation and reward are measured to."""
        return self._legs(self.scen, self.carry.leg)

    def _legs(self, scen: Scenario, leg: Tensor) -> Legs:
        """Every vehicle's leg in force (its one segment when the task has no routes)."""
        if not self.cfg.routed:
            return Legs(scen.start, scen.end, scen.gamma_p)
        return current_leg(scen.waypoints, leg)

    # ------------------------------------------------------------------- agents leave
    def request_leave(self, agent: int, env_mask: Tensor | None = None) -> None:
        """Agent ``agent`` leaves at the next step (terminated then, gone afterwards)."""
        if self.formation and agent == 0:
            raise ValueError("the leader cannot leave in the formation task (only followers)")
        leave = self.carry.leave.clone()
        if env_mask is None:
            leave[:, agent] = True
        else:
            leave[:, agent] = leave[:, agent] | env_mask.to(self.device)
        self.carry = self.carry._replace(leave=leave)

    # --------------------------------------------------------------------------- step
    def check_action(self, action: Tensor) -> Tensor:
        """Raise (or clip, per ``action_out_of_bounds``) for non-finite or out-of-range actions.
        Returns the (E, A) action. Raising costs one host sync per step."""
        if action.shape != (self.E, self.A):
            raise ValueError(
                f"action must have shape ({self.E}, {self.A}), got {tuple(action.shape)}"
            )
        action = action.to(device=self.device, dtype=self.dtype)
        if self.cfg.action_out_of_bounds == "clip":
            action = torch.nan_to_num(action, nan=0.0)
            return torch.minimum(torch.maximum(action, self.act_low), self.act_high)
        bad = ~torch.isfinite(action) | (action < self.act_low) | (action > self.act_high)
        bad = bad & self.carry.active & self.controlled
        if bool(bad.any()):
            e, a = (int(i) for i in bad.nonzero()[0])
            name = self.cfg.agents[a]
            raise ValueError(
                f"action of {name!r} (env {e}) is {float(action[e, a])}, outside its space "
                f"[{float(self.act_low[a])}, {float(self.act_high[a])}]"
            )
        return action

    def step(self, action: Tensor, checked: bool = False) -> Out:
        """Advance every episode by one step under the (E, A) action.

        One pure function (``_step_pure``: action check or clip, heading law, the core's
        closed loop, observations, rewards, dones) does the whole step; with ``sim.compile``
        it is one compiled graph. Nothing is committed when the action check fails."""
        if action.shape != (self.E, self.A):
            raise ValueError(
                f"action must have shape ({self.E}, {self.A}), got {tuple(action.shape)}"
            )
        action = action.to(device=self.device, dtype=self.dtype)
        core = self.core
        s, c, steps, carry, out, bad, u_d, torques, finite = self._step_fn(
            core.state,
            core.ctrl,
            core.steps,
            core.time_offset,
            core.disturbance_gain,
            self.carry,
            self.scen,
            action,
            not checked,
        )
        if bad is not None and bool(bad):  # the one host sync of "raise" mode
            self.check_action(action)  # raises with the offending agent's name
            raise ValueError("action outside its space")  # pragma: no cover (check_action raises)
        core.commit(s, c, steps, commands=(u_d,), finite=finite)
        self.carry, self.out = carry, out
        self.last_command = u_d  # (E, A) the u_d applied this step (after the potential switch)
        self.last_torques = torques  # the core's StepInfo of this step: commanded and applied tau
        return out

    def _step_pure(
        self,
        st: VesselState,
        ctrl,
        steps: Tensor,
        t0: Tensor,
        k_w: Tensor,
        carry: Carry,
        scen: Scenario,
        action: Tensor,
        check: bool,
    ):
        """One whole step as a pure function of the state; returns (state, controller state,
        core steps, carry, out, bad, u_d, torques, finite) with bad the 0-d "some action is out of
        bounds" flag (None when not checked or when clipping) and finite the core's
        ``all_finite`` flag of the new state (None without ``sim.check_finite``)."""
        bad = None
        if check:
            if self.cfg.action_out_of_bounds == "clip":
                action = torch.nan_to_num(action, nan=0.0)
                action = torch.minimum(torch.maximum(action, self.act_low), self.act_high)
            else:
                bad_a = ~torch.isfinite(action) | (action < self.act_low) | (action > self.act_high)
                bad = (bad_a & carry.active & self.controlled).any()
        core = self.core
        t = steps.to(self.dtype) * self.dt  # = core.t
        u_d, r_d, gs, leaving, still = self._pre(st, t, carry, scen, action)
        s, c, info = core.closed_loop(st, ctrl, t, t0, u_d, r_d, k_w)
        if self.station_keeping is not None:  # what eq. (1)'s nominal model left unexplained
            d = force_residual(core.vessel, st, s, info.tau_u, info.tau_r, self.dt)
            carry = carry._replace(
                f_hat=observe_force(carry.f_hat, d, self.dt, self.station_keeping.time_constant)
            )
        steps = steps + 1
        new_carry, out = self._post(
            s, steps.to(self.dtype) * self.dt, info, carry, scen, r_d, gs, leaving, still
        )
        finite = all_finite(s) if core.check_finite else None
        return s, c, steps, new_carry, out, bad, u_d, info, finite

    # the task halves of _step_pure, around the core's closed loop
    def _pre(self, st: VesselState, t: Tensor, carry: Carry, scen: Scenario, action: Tensor):
        cfg = self.cfg
        zero = torch.zeros_like(action)
        gs = carry.gs
        if self.formation:
            legs = self._legs(scen, carry.leg)
            errs = path_errors(st, legs.end, legs.gamma_p)
            if self.law is not None:
                r_d, gs = self.law.step(gs, errs, st, legs.gamma_p, legs.end, self.dt)
            else:
                r_d = (
                    self.heading_fn(errs, carry.y_int)
                    if self.heading_integral
                    else self.heading_fn(errs)
                ).to(action.dtype)
            if cfg.heading_hold_speed is not None:  # at low speed, plain LOS (defined at rest)
                g = cfg.guidance
                psi_err = wrap_angle(errs.psi_e + los_course(errs.y_e, g.delta))  # psi_d - psi
                hold = (g.k_psi * psi_err).clamp(-g.r_max, g.r_max)
                w = (st.u / cfg.heading_hold_speed).clamp(0.0, 1.0)
                r_d = w * r_d + (1.0 - w) * hold
            tl = t[:, 0]
            u_c = scen.speed
            if cfg.speed_burst:
                b = cfg.speed_burst
                burst = (tl >= float(b["start"])) & (tl < float(b["end"]))
                u_c = torch.where(burst, torch.full_like(u_c, float(b["speed"])), u_c)
            # the leader slows near each turn of its route (the route options are set only on
            # a formation route: FleetConfig checks it)
            if cfg.turn_speed is not None:
                ts = cfg.turn_speed
                near = _near_turn(errs.x_e, legs, carry.leg, scen.last_leg, ts)[:, 0]
                u_c = torch.where(near, torch.full_like(u_c, ts["speed"]), u_c)
            u_d = action
            # followers use the u_c they received at t = 0, not the leader's speed now (the
            # leader, whose bearing error to itself is 0, keeps its own command)
            if cfg.potential_field:
                be = _bearings_to_leader(st, scen.alpha_d, legs.gamma_p)
                damping = -self.damping_gain * be.alpha_e_dot.t() if cfg.potential_damping else None
                cmd = formation_speed_command(
                    be.alpha_e.t(), u_d, scen.u_c_known, damping, float(cfg.u_max)
                )
                u_d = torch.where(self.follower_mask > 0, cmd, u_d)
            # on a leg that is not parallel to the leader's, only the part of the speed
            # correction along the leader's leg moves the follower's bearing
            if cfg.follower_speed_projection:
                c = torch.cos(legs.gamma_p - legs.gamma_p[:, :1])
                projected = scen.u_c_known + (u_d - scen.u_c_known) * c
                u_d = torch.where(c < 1.0 - 1e-6, projected.clamp(0.0, cfg.u_max), u_d)
            # each follower runs no faster than the cap near each turn of its own route
            if cfg.follower_turn_speed is not None:
                fts = cfg.follower_turn_speed
                near = _near_turn(errs.x_e, legs, carry.leg, scen.last_leg, fts)
                u_d = torch.where(near, u_d.clamp(max=fts["speed"]), u_d)
            # a follower that turned its corner ahead of the leader waits there
            if cfg.follower_corner_wait:
                lead = carry.leg[:, :1]
                nxt = current_leg(
                    scen.waypoints[:, :1], torch.minimum(lead + 1, scen.last_leg[:, :1])
                )
                u_d = u_d * corner_wait_factor(legs.gamma_p, legs.gamma_p[:, :1], nxt.gamma_p)
            # a follower waiting at rest keeps station against the disturbance
            if self.station_keeping is not None:
                sk, g = self.station_keeping, cfg.guidance
                b = waiting_weight(u_d, st.u, sk) * self.follower_mask
                r_sk, u_sk = hold_commands(
                    sk, carry.f_hat, st, errs.y_e, legs.gamma_p, g.k_psi, g.r_max
                )
                r_d = (1.0 - b) * r_d + b * r_sk
                u_d = u_d + b * u_sk
            if not cfg.leader_controlled:
                u_d = torch.cat((u_c[:, None], u_d[:, 1:]), dim=1)
        else:
            r_d = action
            u_d = scen.speed[:, None].expand_as(action)
            if cfg.random_start_delay is not None:  # at rest until the episode's delay
                u_d = torch.where(t >= scen.start_delay[:, None], u_d, torch.zeros_like(u_d))
        active = carry.active
        leaving = active & (carry.leave | (t >= scen.fault_t))
        still = active & ~leaving
        # vehicles that have left drift with zero commands
        u_d = torch.where(active, u_d, zero)
        r_d = torch.where(active, r_d, zero)
        return u_d, r_d, gs, leaving, still

    def _post(
        self,
        st: VesselState,
        t: Tensor,
        info,
        carry: Carry,
        scen: Scenario,
        r_d,
        gs,
        leaving,
        still,
    ):
        cfg = self.cfg
        steps = carry.steps + 1
        r_d_dot = (r_d - carry.r_d_prev) / self.dt
        leg, completed, y_int0 = carry.leg, carry.completed, carry.y_int
        legs = self._legs(scen, leg)
        # the leg switch (usv_marl/route.py); a switched vehicle's law restarts on the new leg
        if cfg.routed:
            x_e = path_errors(st, legs.end, legs.gamma_p).x_e
            ended = (
                leg_ended(st.x, st.y, x_e, legs.end, float(cfg.acceptance_radius), cfg.switching)
                & still
                & ~completed
            )
            leg, switched, done = advance(leg, scen.last_leg, ended)
            completed = completed | done
            gs = reset_guidance_state(gs, switched)
            y_int0 = torch.where(switched, torch.zeros_like(y_int0), y_int0)
            legs = current_leg(scen.waypoints, leg)
        out, e, y_int = self._observe(st, scen, legs, still, (info, r_d_dot, r_d), t, y_int0)
        term_v = (e.y_e.abs() > cfg.corridor) | (e.x_e > 0) | completed
        ep_term = (term_v & still).any(dim=1, keepdim=True)
        terminated = ep_term | leaving | ~carry.active
        truncated = (steps >= cfg.max_steps)[:, None] & ~terminated
        new_carry = Carry(
            gs, r_d, steps, still, carry.leave & ~leaving, y_int, leg, completed, carry.f_hat
        )
        ended = torch.stack(
            ((terminated | truncated).any(1), terminated.any(1), truncated.any(1)), dim=-1
        )
        return new_carry, out._replace(terminated=terminated, truncated=truncated, ended=ended)

    def _observe(
        self,
        st: VesselState,
        scen: Scenario,
        legs: Legs,
        active: Tensor,
        stepped,
        t: Tensor,
        y_int: Tensor,
    ):
        """Observations, rewards and info of state ``st``; after a step (``stepped`` is
        (info, r_d_dot, r_d)) y_int also advances: y_int_k+1 = y_int_k + dt y_int_dot(y_e_k+1, y_int_k).
        Returns (out, path errors, y_int)."""
        e = path_errors(st, legs.end, legs.gamma_p)
        if stepped is not None and self.integral:
            y_int = pf_integral_step(y_int, e.y_e, self.dt)
        # the formation's terms are computed agent-major, (A, E), as _bearings_to_leader is
        be = _bearings_to_leader(st, scen.alpha_d, legs.gamma_p)
        follower = torch.zeros_like(be.alpha_e, dtype=torch.bool)
        follower[1:] = True
        alpha_e_am = torch.where(follower, be.alpha_e, 0.0)
        alpha_e_dot_am = torch.where(follower, be.alpha_e_dot, 0.0)
        alpha_e, alpha_e_dot, is_f = alpha_e_am.t(), alpha_e_dot_am.t(), follower.t()
        obs_pf = pf_observation(e, y_int if self.cfg.pf_integral else None)
        obs_f = torch.stack((alpha_e, alpha_e_dot), dim=-1)
        obs_pf = torch.where(active[..., None], obs_pf, torch.zeros_like(obs_pf))
        obs_f = torch.where(active[..., None], obs_f, torch.zeros_like(obs_f))
        z = torch.zeros_like(e.y_e)
        if stepped is None:
            tau_u = tau_r = r_d = z
            reward = z
            parts = [z] * _PARTS_WIDTH
        else:
            info, r_d_dot, r_d = stepped
            tau_u, tau_r, r_d = info.tau_u, info.tau_r, r_d.to(z.dtype)
            r_pf = pf_reward(e.x_e, e.y_e, e.psi_e, r_d_dot, self.pf_params)
            reward = r_pf.reward
            parts = [*r_pf.parts.unbind(-1), *r_pf.basis.unbind(-1)]
            if self.formation:
                r_f = formation_reward(alpha_e_am, alpha_e_dot_am)
                f_parts = [p.t() for p in r_f.parts.unbind(-1)] + [z] * (_PARTS_WIDTH - 2)
                reward = torch.where(is_f, r_f.reward.t(), reward)
                parts = [torch.where(is_f, f, p) for f, p in zip(f_parts, parts, strict=True)]
            reward = torch.where(active, reward, z)
            parts = [torch.where(active, p, z) for p in parts]
        # one plane per column (see Out.table)
        table = torch.stack((e.y_e, alpha_e * DEG, tau_u, tau_r, t, r_d, *parts), dim=0)
        none = torch.zeros((z.shape[0], 3), dtype=torch.bool, device=z.device)
        out = Out(obs_pf, obs_f, reward, z.bool(), z.bool(), table.permute(1, 2, 0), none)
        return out, e, y_int

    # ------------------------------------------------------------ save and restore
    def state_dict(self) -> dict:
        """Everything the next step and reset depend on: the core's vessel and controller
        states, the task state, the last outputs and the episode RNG. Tensors, dicts and
        lists only, so it loads with ``torch.load(weights_only=True)``."""
        core = self.core
        d = {
            "core": {
                "state": _pack(core.state),
                "ctrl": _pack(core.ctrl),
                "steps": core.steps,
                "time_offset": core.time_offset,
                "disturbance_gain": core.disturbance_gain,
            },
            "generator": self.generator.get_state(),
        }
        for k in ("scen", "carry", "out", "communication_events", "last_command"):
            if getattr(self, k, None) is not None:
                d[k] = _pack(getattr(self, k))
        return d

    def load_state_dict(self, d: dict) -> None:
        """Restore ``state_dict()``; the task must be built with the same config and reset
        once (the reset gives the structure the saved tensors are put into)."""
        if self.scen is None:
            self.reset()
        core = self.core
        core.state = _unpack(d["core"]["state"], core.state)
        core.ctrl = _unpack(d["core"]["ctrl"], core.ctrl)
        core.steps = _unpack(d["core"]["steps"], core.steps)
        core.time_offset = _unpack(d["core"]["time_offset"], core.time_offset)
        if "disturbance_gain" in d["core"]:  # saved before the gain existed: k_w = 1
            core.disturbance_gain = _unpack(d["core"]["disturbance_gain"], core.disturbance_gain)
        else:
            core.disturbance_gain = torch.ones_like(core.time_offset)
        self.generator.set_state(d["generator"])
        for k in ("scen", "carry", "out", "communication_events", "last_command"):
            if k in d:
                setattr(self, k, _unpack(d[k], getattr(self, k, None)))
        self._relayout()

    def _relayout(self) -> None:
        """After the state was replaced outside ``step``: a traced step checks its layout."""
        if isinstance(self._step_fn, Traced):
            self._step_fn.relayout()

    # ----------------------------------------------------------------- group views
    def group_obs(self, out: Out) -> tuple[Tensor, Tensor]:
        """(leader obs (E, 1, d_pf), follower obs (E, N, d_f)) in float32."""
        lead = out.obs_pf[:, :1]
        fol = out.obs_f[:, 1:] if self.formation else out.obs_pf[:, 1:]
        return lead.float(), fol.float()

    def initial_conditions(self, agent: int = 0) -> dict:
        """What the last reset drew for ``agent`` of every episode (call it right after the
        reset: the pose is the current one): its path's ``start`` and ``end`` (E, 2; of the
        first leg on a route), its ``pose`` (x, y, psi), each (E,), its ``speed`` u_d (E,),
        ``time_offset``, the phase of omega(t) (E,), and ``disturbance_gain``, the factor k_w on
        its amplitude (E,)."""
        sc, st = self.scen, self.core.state
        return {
            "start": sc.start[:, agent],
            "end": sc.end[:, agent],
            "pose": (st.x[:, agent], st.y[:, agent], st.psi[:, agent]),
            "speed": sc.speed,
            "time_offset": self.core.time_offset[:, agent],
            "disturbance_gain": self.core.disturbance_gain[:, agent],
        }

    def reward_part_names(self, group: str) -> tuple[str, ...]:
        """The names of the reward parts (``Out.reward_parts``, first columns) of an agent group:
        ``leader`` or ``follower``; the envs report them under these names."""
        return F_REWARD_PARTS if self._formation_group(group) else PF_REWARD_PARTS

    def _formation_group(self, group: str) -> bool:
        """Whether ``group``'s agents earn the formation reward r_F (followers of a formation
        task), not the path-following one."""
        return self.formation and group == "follower"

    def reward_basis_names(self, group: str) -> tuple[str, ...]:
        """The unit-weight parts of a path-following group's reward (``Out.reward_parts``, the
        columns after ``PF_REWARD_PARTS``; ``rewards.pf_reward_from_basis`` relabels them);
        none for formation followers."""
        return () if self._formation_group(group) else PF_REWARD_BASIS

    @property
    def obs_dims(self) -> tuple[int, int]:
        d_pf = len(self.pf_obs_names)
        return d_pf, (d_pf if self.cfg.task == "path_following" else len(F_OBS_NAMES))

    @property
    def pf_obs_names(self) -> tuple[str, ...]:
        return PF_OBSERVATION_INTEGRAL if self.cfg.pf_integral else PF_OBSERVATION

    @property
    def pf_obs_bounds(self) -> tuple[tuple, tuple]:
        return (
            (PF_INT_OBS_LOW, PF_INT_OBS_HIGH) if self.cfg.pf_integral else (PF_OBS_LOW, PF_OBS_HIGH)
        )

    @property
    def time(self) -> Tensor:
        return self.core.t


def _near_turn(x_e: Tensor, legs: Legs, leg: Tensor, last_leg: Tensor, window: dict) -> Tensor:
    """(E, A) whether each vehicle is within ``window["before"]`` m of the end of a leg that is
    not its route's last, or within ``window["after"]`` m of the start of one that is not its
    first (x_e < 0 is the along-track distance to the leg's end)."""
    length = (legs.end - legs.start).norm(dim=-1)
    return ((-x_e < window["before"]) & (leg < last_leg)) | (
        (length + x_e < window["after"]) & (leg > 0)
    )


def _bearings_to_leader(st: VesselState, alpha_d: Tensor, gamma_p: Tensor) -> BearingErrors:
    """bearing_errors of every vehicle of the (E, A) state to its leader (agent 0), on the
    leader's leg (gamma_p[:, 0]), returned agent-major: each field (A, E).

    Computed on (A, E) views, where the leader's row broadcasts along the envs. In the
    compiled step the loop then runs over E innermost, vectorized, instead of over the A
    agents of each env, which Inductor vectorizes as masked A-lane vectors (docs/envs.md,
    "Throughput"). The values are those of the (E, A) computation."""
    am = VesselState(*(a.t() for a in st))
    leader = VesselState(*(a[:1] for a in am))
    return bearing_errors(leader, am, alpha_d.t(), gamma_p[:, :1].t())


def _where(m: Tensor, new, old):
    """Select ``new`` where the (E,) mask is set, field by field, for NamedTuples of tensors."""
    if isinstance(new, tuple):
        return type(new)(*(_where(m, a, b) for a, b in zip(new, old)))
    mm = m.reshape(m.shape + (1,) * (new.dim() - 1))
    return torch.where(mm, new, old)


def _pack(x):
    """NamedTuples of tensors (nested) as plain dicts, for weights-only checkpoints."""
    if isinstance(x, tuple) and hasattr(x, "_fields"):
        return {f: _pack(v) for f, v in zip(x._fields, x)}
    return x


# fields added after env states were first saved: a state saved without them keeps the live value
_ADDED_FIELDS = {"y_int", "leg", "completed", "waypoints", "last_leg", "ended"}


def _unpack(d, like):
    """Inverse of ``_pack``, using a live value of the same structure as the template."""
    if isinstance(like, Out) and "table" not in d and "info" in d:  # saved before Out.table
        d = {k: v for k, v in d.items() if k not in ("info", "reward_parts")} | {
            "table": torch.cat((d["info"], d["reward_parts"]), dim=-1)
        }
    if isinstance(like, tuple) and hasattr(like, "_fields"):
        d = {**{f: getattr(like, f) for f in _ADDED_FIELDS & set(like._fields) - set(d)}, **d}
        missing = set(like._fields) - set(d)
        if missing:
            raise ValueError(f"saved env state lacks {sorted(missing)} of {type(like).__name__}")
        return type(like)(**{f: _unpack(d[f], getattr(like, f)) for f in like._fields})
    if isinstance(like, Tensor):
        if tuple(d.shape) != tuple(like.shape):
            raise ValueError(
                f"saved env state has shape {tuple(d.shape)}, this env {tuple(like.shape)}"
            )
        return d.to(device=like.device, dtype=like.dtype)
    return d

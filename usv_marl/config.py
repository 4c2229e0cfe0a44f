"""Typed configuration: dataclasses registered in Hydra's ConfigStore, plus validation.

The config tree under ``conf/`` mirrors the package: ``conf/vessel`` (vessel.py),
``conf/controller`` (controller.py), ``conf/guidance`` (guidance.py),
``conf/scenario`` (scenarios), ``conf/sim`` (integration). Every group's YAML files
start from a schema registered here, so a value of the wrong type fails when Hydra
composes the config, and ``validate_*`` check ranges before anything runs: a bad value
ends the program with one line naming the key (``ConfigError``), never a traceback.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import torch
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, OmegaConf, open_dict
from omegaconf.errors import OmegaConfBaseException

from usv_marl.disturbance import gain_range_error
from usv_marl.rewards import sigma_y_error
from usv_marl.vessel import CyberShip2

# how the actions of a seed ensemble of actors combine (guidance.ensemble_reduce, EnsembleActor)
ENSEMBLE_RULES = ("mean", "median")


def check_ensemble_rule(reduce: str) -> None:
    """A ValueError unless ``reduce`` is one of ``ENSEMBLE_RULES`` (for callers of the API; a
    config value is checked by ``validate_guidance``, naming its key)."""
    if reduce not in ENSEMBLE_RULES:
        raise ValueError(f"reduce must be one of {', '.join(ENSEMBLE_RULES)}, got {reduce!r}")


class ConfigError(ValueError):
    """A config value out of its allowed range; the message names the key."""


def check(cond: bool, key: str, msg: str) -> None:
    if not cond:
        raise ConfigError(f"{key}: {msg}")


# A follower's slot: offset (m, its path or route moved to starboard), alpha_d_deg (its bearing
# from the leader relative to the leader's path) and start_along (m, ahead of the leader at t = 0).
FOLLOWER_DEFAULTS = {"offset": 0.0, "alpha_d_deg": 90.0, "start_along": 0.0}


def check_followers(followers, key: str) -> None:
    """The one rule for follower slots, for the formation scenarios and for the envs' own
    ``followers``: known keys only, alpha_d in (-180, 0) or (0, 180) deg, a finite offset and
    start_along, and no two followers in the same slot (the same offset and alpha_d)."""
    slots: list[tuple[float, float]] = []
    for i, f in enumerate(followers):
        unknown = set(f) - set(FOLLOWER_DEFAULTS)
        check(
            not unknown,
            f"{key}[{i}]",
            f"unknown keys {sorted(unknown)} (known: {', '.join(FOLLOWER_DEFAULTS)})",
        )
        g = {**FOLLOWER_DEFAULTS, **f}
        a = g["alpha_d_deg"]
        check(
            _finite(a) and 0 < abs(float(a)) < 180,
            f"{key}[{i}].alpha_d_deg",
            f"must be in (-180, 0) or (0, 180) deg, got {a}",
        )
        check(
            _finite(g["offset"]) and _finite(g["start_along"]),
            f"{key}[{i}]",
            "offset and start_along must be finite",
        )
        slot = (round(float(g["offset"]), 6), round(float(a), 6))
        check(
            slot not in slots,
            f"{key}[{i}]",
            f"has the same slot (offset {slot[0]} m, alpha_d {slot[1]} deg) as follower "
            f"{slots.index(slot) if slot in slots else -1}",
        )
        slots.append(slot)


def _finite(x) -> bool:
    try:
        return math.isfinite(float(x))
    except (TypeError, ValueError):
        return False


# ---------------------------------------------------------------------------- schemas
@dataclass
class VesselConfig:
    """conf/vessel: hydrodynamic model and actuator limits delta(tau).

    Every default of a config lives in its schema here; conf/GROUP/NAME.yaml says what an
    option changes (docs/extending.md)."""

    name: str = "cybership2"
    model: CyberShip2 = field(default_factory=CyberShip2)
    # N: the real thrusters cannot hold 1 m/s against omega (docs/model.md, "Vessel")
    tau_u_max: float = 30.0
    tau_r_max: float = 5.0  # N m


@dataclass
class SimConfig:
    """conf/sim: integration of eq. (1)."""

    dt: float = 0.05  # control period of the letter, s
    substeps: int = 1  # RK4 steps per control period
    method: str = "rk4"  # rk4 | euler
    dtype: str = "float32"  # float32 | float64
    device: str = "cpu"  # cpu | cuda | cuda:N
    compile: bool = False  # torch.compile the closed-loop step (pays off for large batches)
    # stop at the step that produces a NaN/inf state (false: only for benchmarks)
    check_finite: bool = True


@dataclass
class ControllerConfig:
    """conf/controller: the low-level controller (``rbf`` eqs. (3)-(4), or ``pid``)."""

    name: str = "rbf"
    # RBF-NN (eqs. (3)-(4)); letter's values
    nodes: int = 11
    gamma1: float = 4.0  # Gamma_1 = 4 I
    gamma3: float = 4.0  # Gamma_3 = 4 I
    kappa1: float = 0.003
    kappa3: float = 0.5
    K1: float = 2.0
    K3: float = 10.0
    alpha1: float = 5.0
    alpha3: float = 5.0
    mu_u: float = 20.0
    mu_r: float = 20.0
    width: float = 1.0  # Gaussian width b of S(Z) (not given in the letter)
    # the RBF centres spread over this box (not given in the letter)
    u_range: list = field(default_factory=lambda: [0.0, 2.0])
    v_range: list = field(default_factory=lambda: [-0.5, 0.5])
    r_range: list = field(default_factory=lambda: [-0.5, 0.5])
    adapt: bool = True  # false: Gamma = 0 (no adaptation), for the ablation
    # error driving eq. (4): "compensated" (z = e + beta, no weight wind-up under saturation)
    # or "tracking" (u_e, r_e as printed in the letter); see docs/model.md
    adaptation_error: str = "compensated"
    # PID
    kp_u: float = 40.0
    ki_u: float = 10.0
    kd_u: float = 0.0
    kp_r: float = 20.0
    ki_r: float = 5.0
    kd_r: float = 0.0
    # reference filter for u_d_dot, r_d_dot (both controllers), s
    filter_T_u: float = 0.5
    filter_T_r: float = 0.1


@dataclass
class GuidanceConfig:
    """conf/guidance: the law producing r_d (los, plos, ilos, alos, clos; ddpg: the PFACN)."""

    name: str = "los"
    k_psi: float = 1.0  # heading gain of the shared psi_d -> r_d conversion, 1/s
    r_max: float = 0.5  # |r_d| bound, rad/s
    delta: float = 5.0  # look-ahead distance Delta, m (los, ilos, alos, clos; the letter's value)
    k_chi: float = 1.0  # CLOS course gain, 1/s (untuned)
    # CLOS's lead T_c, s: it feeds back the course predicted T_c ahead by the yaw rate, chi_e +
    # T_c r (guidance.CLOS; docs/model.md); 0: Fossen's law (the default)
    course_lead: float = 0.0
    kappa: float = 0.2  # ILOS integral gain (tuned on paper_pf for CyberShip II, docs/model.md)
    # ALOS adaptation gain (Fossen suggests 0.001 for ships; tuned on paper_pf, docs/model.md)
    gamma: float = 0.005
    k1: float = 0.9  # PLOS
    k2: float = 0.18  # PLOS
    checkpoint: str | None = None  # ddpg
    # ddpg: PFACN checkpoints whose r_d are combined (a seed ensemble; not in the letter), instead of checkpoint
    ensemble: list = field(default_factory=list)
    # ddpg: how an ensemble's r_d combine: mean or median; null: mean for guidance.ensemble, an
    # ensemble checkpoint's own rule (experiments/pretrained.py --reduce writes it; mean by default)
    ensemble_reduce: str | None = None


@dataclass
class PathConfig:
    start: list = field(default_factory=lambda: [0.0, 0.0])
    end: list = field(default_factory=lambda: [100.0, 0.0])


@dataclass
class DisturbanceConfig:
    enabled: bool = True
    scale: float = 1.0
    time_offset: float = 0.0  # s, shifts omega(t)


@dataclass
class UncertaintyConfig:
    enabled: bool = True
    scale: float = 1.0


@dataclass
class MeasurementNoiseConfig:
    """White Gaussian noise on what the guidance law measures (beyond the letter): the
    cross-track error y_e (m) and the heading psi (deg), drawn each step; 0: exact."""

    y_e_std: float = 0.0
    psi_std_deg: float = 0.0
    seed: int = 0


@dataclass
class ScenarioConfig:
    """conf/scenario: one path-following scenario (``paper_pf``)."""

    name: str = MISSING
    task: str = MISSING
    path: PathConfig = MISSING
    initial_pose: list = MISSING  # x, y (m), psi (deg)
    initial_velocity: list = MISSING  # u, v (m/s), r (rad/s)
    speed: float = MISSING  # u_d, m/s
    duration: float = MISSING  # s
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)
    uncertainty: UncertaintyConfig = field(default_factory=UncertaintyConfig)
    measurement_noise: MeasurementNoiseConfig = field(default_factory=MeasurementNoiseConfig)


@dataclass
class RouteConfig:
    """A waypoint route (usv_marl/route.py): waypoints [[x, y], ...] (NED, m), the acceptance
    radius R (m) and the switching rule (circle | along_track)."""

    waypoints: list = MISSING
    acceptance_radius: float = MISSING
    switching: str = MISSING


@dataclass
class RouteScenarioConfig:
    """conf/scenario/route.yaml: one vessel along a waypoint route."""

    name: str = MISSING
    task: str = MISSING
    route: RouteConfig = MISSING
    initial_pose: list = MISSING  # x, y (m), psi (deg)
    initial_velocity: list = MISSING  # u, v (m/s), r (rad/s)
    speed: float = MISSING  # u_d, m/s
    # s; None: long enough for the route (usv_marl.route.route_duration)
    duration: float | None = MISSING
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)
    uncertainty: UncertaintyConfig = field(default_factory=UncertaintyConfig)
    measurement_noise: MeasurementNoiseConfig = field(default_factory=MeasurementNoiseConfig)


@dataclass
class FollowerSlot:
    """One follower: its path offset (m to starboard of the leader's path, negative to port),
    its desired bearing alpha_d (deg, in (-180, 0) or (0, 180)) and where it starts
    (m ahead of the leader's start along the path, negative behind)."""

    offset: float = 10.0
    alpha_d_deg: float = 90.0
    start_along: float = 0.0


@dataclass
class BurstConfig:
    start: float = 20.0  # s
    end: float = 30.0  # s
    speed: float = 1.3  # m/s


@dataclass
class FollowerLeave:
    """Follower ``follower`` (0-based index in ``scenario.followers``) leaves at t seconds."""

    follower: int = 0
    t: float = 30.0


@dataclass
class FormationScenarioConfig:
    """conf/scenario/paper_formation.yaml: leader-follower formation."""

    name: str = MISSING
    task: str = MISSING
    path: PathConfig = MISSING
    speed: float = MISSING  # u_c, the common speed exchanged once at t = 0, m/s
    duration: float = MISSING
    followers: list[FollowerSlot] = MISSING
    leader_burst: BurstConfig | None = MISSING
    leaves: list[FollowerLeave] = MISSING  # followers that leave mid-run
    # m/s: below this surge speed each vessel's heading command blends into plain LOS
    # (docs/model.md, "Formation headings at low speed"); null: off
    heading_hold_speed: float | None = MISSING
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)
    uncertainty: UncertaintyConfig = field(default_factory=UncertaintyConfig)


@dataclass
class TurnSpeedConfig:
    """With ``enabled``, a speed near each turn of a vessel's route: ``speed`` (m/s) within
    ``before`` m of the end of every leg but the last and ``after`` m of the start of every leg
    but the first (``turn_speed``: the leader's u_c there; ``follower_turn_speed``: the cap on
    each follower's u_d there, on its own route)."""

    enabled: bool = MISSING
    speed: float = MISSING
    before: float = MISSING
    after: float = MISSING


@dataclass
class StationKeepingConfig:
    """With ``enabled``, a follower waiting at rest keeps station against the disturbance
    (usv_marl/station_keeping.py, docs/model.md "Station keeping while a follower waits")."""

    enabled: bool = MISSING
    speed: float = MISSING  # U_w, m/s: waiting weight 1 at rest, 0 from U_w (command or surge)
    time_constant: float = MISSING  # T_f, s: the force observer's low-pass
    min_force: float = MISSING  # N: below it the hold heading is the leg's course
    cross_track_gain: float = MISSING  # k_y, 1/s: u_sk = sat(-k_y y_e sin(psi - gamma_p))
    max_surge: float = MISSING  # m/s: the bound on |u_sk|


@dataclass
class SurveyScenarioConfig:
    """conf/scenario/survey.yaml: a leader and followers in formation along a waypoint route
    (alpha_d relative to the leader's current leg)."""

    name: str = MISSING
    task: str = MISSING
    route: RouteConfig = MISSING
    # m: each follower cuts its corners on the outside of a turn by a chord from this far
    # before to this far after them (0: it flies its offset route's corners)
    follower_corner_cut: float = MISSING
    # each follower's speed correction projected on its own leg where that leg and the
    # leader's differ (u_d = u_c + (u_d' - u_c) cos(gamma_f - gamma_L))
    follower_speed_projection: bool = MISSING
    # a follower that turned its corner ahead of the leader, onto the leader's next leg's
    # course, waits there: u_d scaled by max(0, cos(gamma_f - gamma_L)) until the leader switches
    follower_corner_wait: bool = MISSING
    follower_station_keeping: StationKeepingConfig = MISSING
    speed: float = MISSING  # u_c, m/s
    duration: float | None = MISSING  # s; None: long enough for the route
    followers: list[FollowerSlot] = MISSING
    leader_burst: BurstConfig | None = MISSING
    turn_speed: TurnSpeedConfig = MISSING
    follower_turn_speed: TurnSpeedConfig = MISSING
    leaves: list[FollowerLeave] = MISSING
    heading_hold_speed: float | None = MISSING  # m/s, as in FormationScenarioConfig
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)
    uncertainty: UncertaintyConfig = field(default_factory=UncertaintyConfig)


@dataclass
class FormationConfig:
    """How followers choose u_d: the FACN, and the potential function of eq. (5)."""

    potential: bool = True  # |alpha_e| < 1 deg: u_d = u_c + zeta_u(alpha_e); else u_d = u_DRL
    # with potential: inside the band eq. (5) also subtracts the follower's along-track speed
    # relative to the leader, (rho_d / |sin alpha_d|) alpha_e_dot (not in the letter;
    # docs/model.md, "A damped eq. (5)"); false: the letter's eq. (5)
    potential_damping: bool = True
    facn_checkpoint: str | None = None  # None: the shipped usv_marl/pretrained/facn.pt
    heading: str = "ddpg"  # every vehicle's path-following law (ddpg = the PFACN, or a baseline)


@dataclass
class EvaluateConfig:
    """Primary config of ``python -m usv_marl.evaluate`` (conf/evaluate.yaml)."""

    vessel: VesselConfig = MISSING
    sim: SimConfig = MISSING
    controller: ControllerConfig = MISSING
    guidance: GuidanceConfig = MISSING
    scenario: Any = MISSING  # ScenarioConfig (path following) or FormationScenarioConfig
    formation: FormationConfig = field(default_factory=FormationConfig)
    seed: int = MISSING
    figures: bool = MISSING
    threads: int = MISSING  # torch threads, 0 = leave torch's default


# --------------------------------------------------------------------------- training
@dataclass
class AlgorithmConfig:
    """conf/algorithm: the actor-critic algorithm and its hyperparameters (usv_marl/agents/actor_critic.py)."""

    name: str = "ddpg"  # ddpg | td3 (ALGORITHMS)
    hidden: list = field(default_factory=lambda: [400, 300])  # ReLU layers of both (letter)
    # the actor's own ReLU layers, the critic keeping hidden (not in the letter; docs/training.md);
    # null: hidden for both
    actor_hidden: list | None = None
    actor_lr: float = 1e-4  # letter
    critic_lr: float = 1e-3  # letter
    gamma: float = 0.99  # letter
    tau: float = 0.001  # soft target update (letter)
    batch_size: int = 128  # letter
    buffer_size: int = 1_000_000  # letter
    noise: str = "gaussian"  # gaussian | ou (Ornstein-Uhlenbeck, theta = ou_theta)
    sigma_init: float = 0.3  # fraction of the action half-range
    sigma_end: float = 0.05
    # frames over which sigma goes from init to end; 0: the stage's frames
    annealing_frames: int = 0
    ou_theta: float = 0.15
    weight_decay: float = 0.0
    # X_PF is divided by this before the first layer (not in the letter)
    pf_obs_scale: list = field(default_factory=lambda: [3.1416, 0.5, 10.0, 1.0, 100.0, 1.0])
    pf_int_scale: float = 5.0  # y_int is divided by this (with env.pf_integral)
    # a fixed feature map before the first layer of both networks of a path-following stage
    # (not in the letter; docs/training.md): course, X_PF plus the course angles
    # chi_e = atan2(y_e_dot, |x_e_dot|) and chi_d = -atan(y_e / Delta) (agents.CourseFeatures);
    # course_heading_free, the same for the critic and, for the actor, without psi_e
    # (agents.HeadingFreeCourseFeatures); null: X_PF as it is
    pf_features: str | None = None
    # the PFACN odd under the mirror about the path, r_d(M X) = -r_d(X) as for LOS and CLOS
    # (not in the letter; docs/training.md, agents.MirrorOdd): a law that cannot hold a steady
    # offset of one sign on every path; false: the letter's free network
    pf_mirror_odd: bool = False
    formation_obs_scale: list = field(default_factory=lambda: [0.1, 0.05])  # X_F (rad, rad/s)
    # Adam's fused kernel on cpu/cuda: the same rule, other rounding (faster: see the bench)
    fused_adam: bool = False
    compile: bool = False  # the whole update (losses, backward, Adam, targets) as one graph
    policy_delay: int = 1  # critic steps per actor step and target update (TD3: 2)
    # TD3's target policy smoothing (unused by DDPG): std, fraction of the action half-range
    target_noise: float = 0.2
    target_noise_clip: float = 0.5  # ... clipped to +- this fraction
    critic_layer_norm: bool = False  # LayerNorm after each hidden layer of the critic
    # a jump-start (not in the letter; docs/training.md): a path-following stage from scratch acts
    # with this law (clos: a static function of X_PF) plus the exploration noise for its first
    # prior_frames (instead of budget.init_random_frames of uniform random actions), fits the
    # actor to it on those observations (prior_fit_updates steps of behaviour cloning), then
    # trains the critic alone for prior_critic_updates updates before the actor learns; null: off
    # an asymmetric critic (not in the letter; docs/training.md): in path-following stages the
    # critic also reads the previous command r_d,k-1 (the env's info "r_d"), on which the target
    # reward's rate penalty depends and which X_PF does not carry; the actor's inputs stay X_PF
    critic_previous_action: bool = False
    prior: str | None = None
    # the prior's course gain k_chi (prior: clos), in the jump-start and the pull; null: the
    # law's own (guidance.k_chi's default, 1/s)
    prior_k_chi: float | None = None
    # the prior's course lead (prior: clos; guidance.course_lead), s, in the jump-start and the
    # pull; null: the law's own (guidance.course_lead's default, no lead)
    prior_course_lead: float | None = None
    # the course lead of the pull's law alone (prior_pull > 0), s; null: the jump-start's law
    prior_pull_course_lead: float | None = None
    prior_frames: int = 10000
    prior_fit_updates: int = 2000
    prior_critic_updates: int = 2000
    # a transferred stage (init_from) trains the critic alone for its first this many updates,
    # so that it learns the new reward before the actor follows its gradient (not in the
    # letter; docs/training.md); 0: off, the actor learns from the first update
    transfer_critic_updates: int = 0
    # a transferred stage's actor steps also pull it toward the source's actor, with this weight
    # on the mean squared action gap in half-ranges against the actor loss scaled to 1
    # (ActorCriticAgent.anchor_to; not in the letter, docs/training.md); 0: off
    transfer_actor_anchor: float = 0.0
    # a pull toward the prior's law where the reward has no slope (not in the letter;
    # docs/training.md): every actor step of a path-following stage, the source and the
    # transferred ones, minimises the actor loss scaled to 1 plus prior_pull * mean(w ((a -
    # law(X_PF)) / half)^2), w = 1 - exp(-y_e^2 / (2 prior_pull_width^2)): nil on the path, 1
    # far from it (ActorCriticAgent.pull_to); needs algorithm.prior; 0: off
    prior_pull: float = 0.0
    prior_pull_width: float = 3.0  # m
    # a transferred path-following stage starts with its source's whole replay buffer, every
    # stored n-step reward relabelled with this stage's reward (stage_loop.carried_replay; not
    # in the letter, docs/training.md); false: it starts with an empty buffer
    transfer_replay: bool = False
    # a Polyak average of the actor's weights, a_bar <- a_bar + rate (a - a_bar) after each actor
    # step, is what a stage evaluates and hands on (ActorCriticAgent.average; not in the letter,
    # docs/training.md); the online actor still explores and learns; 0: off, the online actor
    actor_average_rate: float = 0.0
    # the actor's learning rate falls linearly over each stage's frames, actor_lr (1 - d t / T)
    # at frame t of T, so that the stage ends on small steps (set_actor_lr_scale; not in the
    # letter, docs/training.md); 0: off, actor_lr throughout; 0.9: it ends at a tenth
    actor_lr_decay: float = 0.0
    # each actor step also pays c_a ((pi(s') - pi(s)) / dt)^2, the squared rate of the actor's own
    # command over one control period (s' the observation dt later; in the units of the target
    # reward's c r_d_dot^2), in every stage (ActorCriticAgent; not in the letter, docs/training.md);
    # 0: off
    actor_rate_penalty: float = 0.0
    # true: that term prices the rate's absolute value, c_a |pi(s') - pi(s)| / dt, the total
    # variation of the command that docs/model.md's command_total_variation sums, in place of its
    # square (not in the letter; docs/training.md); false: the square
    actor_rate_l1: bool = False
    # each actor step also pays actor_spatial_penalty * mean(((pi(s) - pi(s + eps)) / half)^2),
    # eps ~ N(0, (actor_spatial_sigma * scale)^2) per input (scale: the input's obs scale), the
    # action's gap in half-ranges between nearby observations: CAPS's spatial smoothness (Mysore
    # et al. 2021), a bound on the policy's gain (ActorCriticAgent; not in the letter,
    # docs/training.md); 0: off
    actor_spatial_penalty: float = 0.0
    actor_spatial_sigma: float = 0.05


@dataclass
class BudgetConfig:
    """conf/budget: how much experience each stage collects, and how it is used."""

    name: str = MISSING
    num_envs: int = MISSING  # parallel episodes collected as one batch (UsvFleetEnv)
    pf_frames: int = MISSING  # transitions of a path-following stage from scratch (pf_source)
    # transitions of a transferred path-following stage (pf_target)
    pf_transfer_frames: int = MISSING
    formation_frames: int = MISSING
    init_random_frames: int = MISSING  # uniform random actions first
    updates_per_step: int = MISSING  # gradient updates per batched env step (UTD = this / num_envs)
    formation_updates_per_step: int | None = (
        MISSING  # the formation stage's; None: updates_per_step
    )
    n_step: int = MISSING  # n-step returns; 1 is the letter's one-step DDPG
    # soft-update rate of the target networks: in training the one key (algorithm.tau follows it)
    tau: float = MISSING
    checkpoint_every_frames: int = MISSING
    # stages with select: best score the deterministic actor on these held-out episodes of the
    # training distribution (cfg.env), the same episodes every time (their own seed)
    validation_every_frames: int = MISSING
    validation_episodes: int = MISSING
    validation_seed: int = MISSING
    # select: best_smooth: a validation passes when at least this fraction of its episodes
    # converge and their median RMSE after 25 s is at most this (m)
    validation_min_converged: float = MISSING
    validation_max_median_rmse: float = MISSING


@dataclass
class TrainEnvConfig:
    """Distribution of training episodes (documented in docs/training.md)."""

    max_steps: int = MISSING  # 30 s episodes, as the letter
    path_length: float = MISSING  # m, as paper_pf (the formation stage's leader path)
    # path following: the length of each episode's path, so that x_e (an input of the PFACN,
    # measured from the end point) covers what a 60 s evaluation on a 100 m path sees; null: path_length
    random_path_length: list | None = MISSING
    random_speed: list = MISSING  # constant u_d per episode, m/s
    random_y_e: list = MISSING  # initial cross-track offset, m
    # initial heading vs the path, deg
    random_psi_deg: list = MISSING
    random_path_angle_deg: list = MISSING
    random_time_offset: list = MISSING  # phase of omega(t), s
    # a factor k_w on omega(t)'s amplitude per episode, drawn in [low, high] (not in the letter;
    # docs/training.md); null: the scenario's amplitude (k_w = 1)
    random_disturbance_scale: list | None = MISSING
    # path following: u_d = 0 for a delay drawn in [low, high] s at the start of each episode,
    # then the episode's speed (not in the letter; docs/training.md); null: off
    random_start_delay: list | None = MISSING
    disturbance: bool = MISSING
    uncertainty: bool = MISSING
    # path following: X_PF gets y_int, a banded leaky integral of y_e, as a seventh input
    # (not in the letter; docs/model.md)
    pf_integral: bool = MISSING
    # formation stage: leader + followers on offset paths, starting at random along-track
    # offsets from their slots; the leader holds formation_speed (u_c)
    formation_followers: list = MISSING
    # formation stage: below this surge speed (m/s) each vessel's heading command blends into
    # plain LOS (docs/model.md, "Formation headings at low speed"); null: off
    heading_hold_speed: float | None = MISSING
    # formation stage: train with eq. (5) applied, as the evaluation applies it (u_d = u_c +
    # zeta_u(alpha_e) where |alpha_e| < 1 deg; not in the letter, which trains the FACN alone)
    formation_potential: bool = MISSING
    # with formation_potential: eq. (5) damped by the relative along-track speed, as
    # formation.potential_damping evaluates it (docs/model.md, "A damped eq. (5)")
    formation_potential_damping: bool = MISSING
    random_start_along: list = MISSING  # m, per follower
    formation_speed: float = MISSING
    # a random waypoint route per episode instead of one segment (usv_marl/envs/fleet.py:
    # random_route): {legs: [lo, hi], max_turn_deg: deg, leg_length: [lo, hi] m}; null: a segment
    random_route: dict | None = MISSING
    acceptance_radius: float = MISSING  # m, R of the leg switch on a random route


@dataclass
class RewardConfig:
    lambda_x: float = 1.0
    lambda_y: float = 1.0
    c: float = 0.0
    # m, the width of r_ye = exp(-0.5 (y_e / sigma_y)^2); 1: the letter's (rewards.PFRewardParams)
    sigma_y: float = 1.0


SELECT = ("last", "best", "best_converged", "best_smooth")


@dataclass
class StageConfig:
    """One stage of a curriculum: a task, its reward, and what it starts from."""

    name: str = MISSING
    task: str = "path_following"
    reward: RewardConfig = field(default_factory=RewardConfig)
    init_from: str | None = None  # name of an earlier stage, or a checkpoint path
    frames: int = 0  # 0: the budget's frames for the task
    # which of the stage's policies it hands on (and exports): "last"; "best", the one with the
    # highest return on the budget's held-out validation episodes (drawn from cfg.env, never the
    # evaluation scenario); "best_converged" (path following), the one under which most of those
    # episodes converge (|y_e| < 0.5 m held from 40 s), then the lower median RMSE after 25 s;
    # "best_smooth" (path following), of the policies that meet the budget's validation bar
    # (validation_min_converged, validation_max_median_rmse) the one with the lowest median total
    # variation of r_d, else best_converged's choice; the test scenarios play no part (SELECT)
    select: str = "last"
    # this stage's changes to the training distribution (keys of env, e.g. random_route); {}: env
    env: dict = field(default_factory=dict)
    # this stage's changes to the algorithm (keys of algorithm, e.g. actor_lr for a transfer that
    # fine-tunes); {}: algorithm
    algorithm: dict = field(default_factory=dict)


@dataclass
class CurriculumConfig:
    stages: list[StageConfig] = field(default_factory=list)
    # the frozen PFACN of formation stages: null uses the last path-following stage before them
    pf_checkpoint: str | None = None


@dataclass
class LiveEvalConfig:
    """live_eval (conf/train.yaml): the evaluation every stage runs while it trains (values in YAML)."""

    points: int = MISSING  # evaluations per stage, evenly spaced in frames, the last at the end
    # path following: fixed training-distribution episodes beside the scenario
    episodes: int = MISSING
    seed: int = MISSING  # ... drawn with this seed
    gif: bool = MISSING  # fleet.gif of the final evaluation in the stage folder


@dataclass
class TrainConfig:
    """Primary config of ``python -m usv_marl.train`` (conf/train.yaml)."""

    experiment: str = MISSING
    vessel: VesselConfig = MISSING
    sim: SimConfig = MISSING
    controller: ControllerConfig = MISSING
    algorithm: AlgorithmConfig = MISSING
    budget: BudgetConfig = MISSING
    scenario: ScenarioConfig = MISSING  # evaluation scenario (paper_pf)
    env: TrainEnvConfig = field(default_factory=TrainEnvConfig)
    eval_formation: FormationScenarioConfig = MISSING  # scenario@eval_formation in train.yaml
    curriculum: CurriculumConfig = field(default_factory=CurriculumConfig)
    live_eval: LiveEvalConfig = field(default_factory=LiveEvalConfig)
    seed: int = MISSING
    device: str = MISSING
    threads: int = MISSING
    runs_dir: str = MISSING  # stage checkpoints live under here
    # one TensorBoard run per stage under here (usv_marl/dashboard.py)
    tensorboard_dir: str = MISSING
    cache: bool = MISSING  # skip a stage whose checkpoint for the same stage config exists
    resume: bool = MISSING  # continue an interrupted stage from its last checkpoint (stage_last.pt)
    progress: bool = MISSING
    export: str | None = None  # write the last stage's actor checkpoint here


def register_configs() -> None:
    cs = ConfigStore.instance()
    cs.store(group="vessel", name="vessel_schema", node=VesselConfig)
    cs.store(group="sim", name="sim_schema", node=SimConfig)
    cs.store(group="controller", name="controller_schema", node=ControllerConfig)
    cs.store(group="guidance", name="guidance_schema", node=GuidanceConfig)
    cs.store(group="scenario", name="pf_scenario_schema", node=ScenarioConfig)
    cs.store(group="scenario", name="formation_scenario_schema", node=FormationScenarioConfig)
    cs.store(group="scenario", name="route_scenario_schema", node=RouteScenarioConfig)
    cs.store(group="scenario", name="survey_scenario_schema", node=SurveyScenarioConfig)
    cs.store(name="evaluate_schema", node=EvaluateConfig)
    cs.store(group="algorithm", name="algorithm_schema", node=AlgorithmConfig)
    cs.store(group="budget", name="budget_schema", node=BudgetConfig)
    cs.store(name="train_schema", node=TrainConfig)


# ------------------------------------------------------------------------- validation
KNOWN_CONTROLLERS = ("rbf", "pid")
KNOWN_METHODS = ("rk4", "euler")
KNOWN_DTYPES = ("float32", "float64")


def validate_vessel(c) -> None:
    check(c.tau_u_max > 0, "vessel.tau_u_max", f"must be > 0 N, got {c.tau_u_max}")
    check(c.tau_r_max > 0, "vessel.tau_r_max", f"must be > 0 N m, got {c.tau_r_max}")
    m = c.model
    for k in ("m", "I_z"):
        check(getattr(m, k) > 0, f"vessel.model.{k}", f"must be > 0, got {getattr(m, k)}")


# The largest control period at which the closed loop stays finite on paper_pf with each
# controller's default gains (measured, docs/model.md: the RBF loop blows up from 0.11 s, with
# RK4 or Euler and any number of substeps; PID holds to 0.3 s, the largest value tried).
STABLE_DT_MAX = {"rbf": 0.1, "pid": 0.3}


def check_device(value, key: str) -> None:
    """A device this torch build can use: cpu, cuda[:N] with CUDA present, or mps where it exists."""
    try:
        dev = torch.device(str(value))
    except (RuntimeError, TypeError, ValueError):
        raise ConfigError(f"{key}: {value!r} is not a device (cpu, cuda, cuda:N, mps)") from None
    if dev.type == "cuda":
        check(
            torch.cuda.is_available(),
            key,
            f"{value!r} asked for, but this torch build ({torch.__version__}) has no "
            "usable CUDA: use cpu, or install a CUDA build of torch (README)",
        )
        check(
            dev.index is None or dev.index < torch.cuda.device_count(),
            key,
            f"{value!r}: this machine has {torch.cuda.device_count()} CUDA device(s)",
        )
    elif dev.type == "mps":
        mps = getattr(torch.backends, "mps", None)
        check(
            mps is not None and mps.is_available(),
            key,
            f"{value!r} asked for, but MPS is not available here: use cpu",
        )
    else:
        check(dev.type == "cpu", key, f"{value!r}: only cpu, cuda[:N] and mps are supported")


def validate_sim(c) -> None:
    check(_finite(c.dt) and c.dt > 0, "sim.dt", f"must be a finite number > 0 s, got {c.dt}")
    check(c.substeps >= 1, "sim.substeps", f"must be >= 1, got {c.substeps}")
    check(
        c.method in KNOWN_METHODS, "sim.method", f"must be one of {KNOWN_METHODS}, got {c.method!r}"
    )
    check(c.dtype in KNOWN_DTYPES, "sim.dtype", f"must be one of {KNOWN_DTYPES}, got {c.dtype!r}")
    check_device(c.device, "sim.device")


def validate_closed_loop(sim, controller) -> None:
    """sim.dt within the range where the closed loop with this controller is stable."""
    bound = STABLE_DT_MAX.get(controller.name)
    if bound is not None:
        check(
            sim.dt <= bound,
            "sim.dt",
            f"{sim.dt:g} s is above {bound:g} s, the largest control period at which the "
            f"closed loop with controller={controller.name} is stable (docs/model.md)",
        )


def validate_controller(c) -> None:
    check(
        c.name in KNOWN_CONTROLLERS,
        "controller.name",
        f"must be one of {KNOWN_CONTROLLERS}, got {c.name!r}",
    )
    check(
        c.adaptation_error in ("compensated", "tracking"),
        "controller.adaptation_error",
        f"must be 'compensated' or 'tracking', got {c.adaptation_error!r}",
    )
    check(c.nodes >= 1, "controller.nodes", f"must be >= 1 RBF node, got {c.nodes}")
    for k in (
        "gamma1",
        "gamma3",
        "kappa1",
        "kappa3",
        "alpha1",
        "alpha3",
        "mu_u",
        "mu_r",
        "filter_T_u",
        "filter_T_r",
    ):
        check(getattr(c, k) >= 0, f"controller.{k}", f"must be >= 0, got {getattr(c, k)}")
    for k in ("K1", "K3", "width"):
        check(getattr(c, k) > 0, f"controller.{k}", f"must be > 0, got {getattr(c, k)}")
    for k in ("u_range", "v_range", "r_range"):
        v = list(getattr(c, k))
        check(
            len(v) == 2 and v[0] < v[1],
            f"controller.{k}",
            f"must be [low, high] with low < high, got {v}",
        )


def validate_guidance(c) -> None:
    check(c.r_max > 0, "guidance.r_max", f"must be > 0 rad/s, got {c.r_max}")
    check(c.k_psi > 0, "guidance.k_psi", f"must be > 0 1/s, got {c.k_psi}")
    check(c.delta > 0, "guidance.delta", f"must be > 0 m, got {c.delta}")
    check(c.k_chi > 0, "guidance.k_chi", f"must be > 0 1/s, got {c.k_chi}")
    check(c.course_lead >= 0, "guidance.course_lead", f"must be >= 0 s, got {c.course_lead}")
    check(c.k1 > 0, "guidance.k1", f"must be > 0, got {c.k1}")
    # a checkpoint under another law would be ignored without a word (evaluate, formation.heading)
    check(
        c.get("checkpoint") is None or c.name == "ddpg",
        "guidance.checkpoint",
        f"is a PFACN checkpoint: needs guidance=ddpg, not {c.name!r}",
    )
    ens = list(c.get("ensemble") or [])
    if ens:
        check(
            c.name == "ddpg",
            "guidance.ensemble",
            f"combines PFACN checkpoints: needs guidance=ddpg, not {c.name!r}",
        )
        check(len(ens) >= 2, "guidance.ensemble", f"needs two or more checkpoints, got {len(ens)}")
        check(
            c.checkpoint is None,
            "guidance.ensemble",
            "set either guidance.checkpoint or guidance.ensemble, not both",
        )
    rule = c.get("ensemble_reduce")
    if rule is not None:
        check(
            rule in ENSEMBLE_RULES,
            "guidance.ensemble_reduce",
            f"must be one of {', '.join(ENSEMBLE_RULES)} (or null), got {rule!r}",
        )
        check(
            c.name == "ddpg",
            "guidance.ensemble_reduce",
            f"combines PFACN checkpoints: needs guidance=ddpg, not {c.name!r}",
        )


def _point(v, key: str, n: int = 2) -> list[float]:
    v = list(v) if v is not None else []
    check(len(v) == n and all(_finite(a) for a in v), key, f"must be {n} finite numbers, got {v}")
    return [float(a) for a in v]


def validate_route(r, key: str = "scenario.route") -> None:
    """A waypoint route: >= 2 finite waypoints, no two consecutive equal, 0 < R <= half the
    shortest leg, a known switching rule."""
    from usv_marl.route import SWITCHING, check_waypoints

    try:
        wp = [list(p) for p in r.waypoints]
    except TypeError:
        raise ConfigError(
            f"{key}.waypoints: must be a list of [x, y] points, got {r.waypoints}"
        ) from None
    try:
        check_waypoints(wp, r.acceptance_radius, key)
    except ValueError as err:
        raise ConfigError(str(err)) from None
    check(
        r.switching in SWITCHING,
        f"{key}.switching",
        f"must be one of {', '.join(SWITCHING)}, got {r.switching!r}",
    )


def resolve_route_duration(c) -> float:
    """``scenario.duration`` of a route scenario, filled in when it is null (route length at
    the scenario speed, plus margin: usv_marl.route.route_duration)."""
    from usv_marl.route import route_duration

    if c.duration is None:
        check(
            _finite(c.speed) and c.speed > 0,
            "scenario.speed",
            f"must be > 0 m/s for a route without a duration, got {c.speed}",
        )
        c.duration = route_duration([list(p) for p in c.route.waypoints], float(c.speed))
    return float(c.duration)


def _check_duration_and_speed(c) -> None:
    """A scenario's duration (> 0 s) and speed (>= 0 m/s), for every scenario validator."""
    check(
        _finite(c.duration) and c.duration > 0,
        "scenario.duration",
        f"must be a finite number > 0 s, got {c.duration}",
    )
    check(
        _finite(c.speed) and c.speed >= 0,
        "scenario.speed",
        f"must be a finite number >= 0 m/s, got {c.speed}",
    )


def _validate_route_or_path(c) -> None:
    """A scenario's waypoint route (its null duration filled in) or its straight path."""
    if c.get("route") is not None:
        validate_route(c.route)
        resolve_route_duration(c)
    else:
        s = _point(c.path.start, "scenario.path.start")
        e = _point(c.path.end, "scenario.path.end")
        check(
            math.hypot(e[0] - s[0], e[1] - s[1]) > 1e-6,
            "scenario.path",
            f"start equals end ({s}): a path needs two distinct points",
        )


def _check_heading_hold(v, key: str) -> None:
    check(
        v is None or (_finite(v) and v > 0),
        key,
        f"must be null or a surge speed > 0 m/s, got {v}",
    )


def validate_formation_scenario(c) -> None:
    _validate_route_or_path(c)
    _check_duration_and_speed(c)
    _check_heading_hold(c.get("heading_hold_speed"), "scenario.heading_hold_speed")
    for name in ("turn_speed", "follower_turn_speed"):
        ts = c.get(name)
        if ts is not None and ts.enabled:
            for k in ("speed", "before", "after"):
                check(
                    _finite(ts[k]) and ts[k] >= 0,
                    f"scenario.{name}.{k}",
                    f"must be a finite number >= 0, got {ts[k]}",
                )
    sk = c.get("follower_station_keeping")
    if sk is not None and sk.enabled:
        from usv_marl.station_keeping import StationKeeping

        for k in StationKeeping._fields:
            check(
                _finite(sk[k]) and sk[k] > 0,
                f"scenario.follower_station_keeping.{k}",
                f"must be a finite number > 0, got {sk[k]}",
            )
        check(
            sk.speed > sk.max_surge,
            "scenario.follower_station_keeping.speed",
            f"must exceed max_surge ({sk.max_surge} m/s; a vessel at its own hold surge still "
            f"waits), got {sk.speed}",
        )
    if c.get("route") is not None:
        from usv_marl.route import check_offset_routes

        try:
            check_offset_routes(
                c.route.waypoints,
                float(c.route.acceptance_radius),
                [float(f.offset) for f in c.followers],
                "scenario.followers",
            )
        except ValueError as err:
            raise ConfigError(str(err)) from None
        cut = c.get("follower_corner_cut", 0.0)
        check(
            _finite(cut) and cut >= 0,
            "scenario.follower_corner_cut",
            f"must be a finite number >= 0 m, got {cut}",
        )
        if cut > 0:
            from usv_marl.route import check_cut_routes

            try:
                check_cut_routes(
                    c.route.waypoints,
                    float(c.route.acceptance_radius),
                    [float(f.offset) for f in c.followers],
                    float(cut),
                    "scenario.follower_corner_cut",
                )
            except ValueError as err:
                raise ConfigError(str(err)) from None
    check(
        len(c.followers) > 0,
        "scenario.followers",
        "is empty: the formation task needs at least one follower",
    )
    check_followers(c.followers, "scenario.followers")
    b = c.leader_burst
    if b is not None:
        check(
            0 <= b.start < b.end,
            "scenario.leader_burst",
            f"needs 0 <= start < end, got start={b.start}, end={b.end}",
        )
        check(b.speed >= 0, "scenario.leader_burst.speed", f"must be >= 0 m/s, got {b.speed}")
    for i, lv in enumerate(c.get("leaves") or []):
        check(
            0 <= int(lv.follower) < len(c.followers),
            f"scenario.leaves[{i}].follower",
            f"must be a follower index in [0, {len(c.followers) - 1}], got {lv.follower}",
        )
        check(
            _finite(lv.t) and 0 <= lv.t <= c.duration,
            f"scenario.leaves[{i}].t",
            f"must be in [0, {c.duration}] s, got {lv.t}",
        )
    check(
        c.disturbance.scale >= 0,
        "scenario.disturbance.scale",
        f"must be >= 0, got {c.disturbance.scale}",
    )


def validate_pf_scenario(c) -> None:
    _validate_route_or_path(c)
    _point(c.initial_pose, "scenario.initial_pose", 3)
    _point(c.initial_velocity, "scenario.initial_velocity", 3)
    _check_duration_and_speed(c)
    check(
        c.disturbance.scale >= 0,
        "scenario.disturbance.scale",
        f"must be >= 0, got {c.disturbance.scale}",
    )
    check(
        c.uncertainty.scale >= 0,
        "scenario.uncertainty.scale",
        f"must be >= 0, got {c.uncertainty.scale}",
    )
    n = c.get("measurement_noise")
    if n is not None:
        for k in ("y_e_std", "psi_std_deg"):
            check(
                _finite(n[k]) and n[k] >= 0,
                f"scenario.measurement_noise.{k}",
                f"must be a finite number >= 0, got {n[k]}",
            )


# The tasks of the fleet envs, each with the agent group whose shared policy its stage trains:
# the one list of task names (usv_marl.envs.TASKS and the curriculum's stage check read it).
TASK_GROUP = {"path_following": "leader", "formation": "follower"}
TASKS = tuple(TASK_GROUP)


def check_complete(c) -> None:
    """Every key is set: a schema field marked MISSING has its value in YAML only, so a config
    file that leaves one out fails here, with one line naming the key."""
    missing = sorted(OmegaConf.missing_keys(c)) if OmegaConf.is_config(c) else []
    check(not missing, missing[0] if missing else "", "is not set: its config file must give it")


def _layer_widths(v) -> bool:
    """``v`` is one or more layer widths: integers >= 1."""
    return len(v) >= 1 and all(isinstance(h, int) and not isinstance(h, bool) and h >= 1 for h in v)


def validate_train(c) -> None:
    check_complete(c)
    check_device(c.device, "device")
    check(
        str(c.sim.device) == str(c.device),
        "sim.device",
        f"follows device in training (got sim.device={c.sim.device}, device={c.device}): "
        "set device=... only",
    )
    check(0 < c.budget.tau <= 1, "budget.tau", f"must be in (0, 1], got {c.budget.tau}")
    check(
        c.algorithm.tau == c.budget.tau,
        "algorithm.tau",
        f"follows budget.tau in training (got algorithm.tau={c.algorithm.tau}, "
        f"budget.tau={c.budget.tau}): set budget.tau=... only",
    )
    validate_vessel(c.vessel)
    validate_sim(c.sim)
    validate_controller(c.controller)
    validate_closed_loop(c.sim, c.controller)
    validate_pf_scenario(c.scenario)
    _check_heading_hold(
        c.eval_formation.get("heading_hold_speed"), "eval_formation.heading_hold_speed"
    )
    a, b = c.algorithm, c.budget
    from usv_marl.agents.actor_critic import ALGORITHMS, PF_FEATURES

    check(
        a.name in ALGORITHMS,
        "algorithm.name",
        f"must be one of {', '.join(ALGORITHMS)}, got {a.name!r}",
    )
    check(
        a.policy_delay >= 1,
        "algorithm.policy_delay",
        f"must be >= 1 critic step per actor step, got {a.policy_delay}",
    )
    check(
        a.target_noise >= 0 and a.target_noise_clip >= 0,
        "algorithm.target_noise",
        f"target_noise and target_noise_clip must be >= 0, got {a.target_noise}, {a.target_noise_clip}",
    )
    check(
        _layer_widths(a.hidden),
        "algorithm.hidden",
        f"must be one or more layer widths >= 1, got {list(a.hidden)}",
    )
    check(
        a.actor_hidden is None or _layer_widths(a.actor_hidden),
        "algorithm.actor_hidden",
        f"must be null or one or more layer widths >= 1, got {a.actor_hidden}",
    )
    check(
        a.noise in ("gaussian", "ou"),
        "algorithm.noise",
        f"must be 'gaussian' or 'ou', got {a.noise!r}",
    )
    check(0 < a.tau <= 1, "algorithm.tau", f"must be in (0, 1], got {a.tau}")
    check(
        0 <= a.actor_average_rate < 1,
        "algorithm.actor_average_rate",
        f"must be in [0, 1), got {a.actor_average_rate}",
    )
    check(
        0 <= a.actor_lr_decay <= 1,
        "algorithm.actor_lr_decay",
        f"must be in [0, 1], got {a.actor_lr_decay}",
    )
    check(a.prior in (None, "clos"), "algorithm.prior", f"must be null or 'clos', got {a.prior!r}")
    *first, last = ["null", *map(repr, PF_FEATURES)]
    check(
        a.pf_features is None or a.pf_features in PF_FEATURES,
        "algorithm.pf_features",
        f"must be {', '.join(first)} or {last}, got {a.pf_features!r}",
    )
    check(
        a.prior_pull <= 0 or a.prior is not None,
        "algorithm.prior_pull",
        f"pulls toward algorithm.prior's law, which is null: set algorithm.prior=clos "
        f"(got prior_pull={a.prior_pull})",
    )
    check(
        a.prior_pull_width > 0,
        "algorithm.prior_pull_width",
        f"must be > 0 (m), got {a.prior_pull_width}",
    )
    check(
        not a.critic_previous_action or a.name == "ddpg",
        "algorithm.critic_previous_action",
        f"needs algorithm=ddpg (TorchRL's TD3Loss gives its critics the actor's inputs only), "
        f"got algorithm={a.name}",
    )
    for k in (
        "prior_frames",
        "prior_fit_updates",
        "prior_critic_updates",
        "transfer_critic_updates",
        "transfer_actor_anchor",
        "prior_pull",
        "actor_rate_penalty",
        "actor_spatial_penalty",
    ):
        check(a[k] >= 0, f"algorithm.{k}", f"must be >= 0, got {a[k]}")
    check(
        not a.actor_rate_l1 or a.actor_rate_penalty > 0,
        "algorithm.actor_rate_l1",
        "prices the actor's rate term, which is off: set algorithm.actor_rate_penalty > 0",
    )
    check(
        a.prior_k_chi is None or a.prior_k_chi > 0,
        "algorithm.prior_k_chi",
        f"must be null or > 0 (1/s), got {a.prior_k_chi}",
    )
    check(
        a.prior_k_chi is None or a.prior is not None,
        "algorithm.prior_k_chi",
        "is the gain of algorithm.prior's law, which is null: set algorithm.prior=clos",
    )
    for k in ("prior_course_lead", "prior_pull_course_lead"):
        check(a[k] is None or a[k] >= 0, f"algorithm.{k}", f"must be null or >= 0 s, got {a[k]}")
    check(
        a.prior_course_lead is None or a.prior is not None,
        "algorithm.prior_course_lead",
        "is the lead of algorithm.prior's law, which is null: set algorithm.prior=clos",
    )
    lead = a.prior_pull_course_lead
    check(
        lead is None or (a.prior is not None and a.prior_pull > 0),
        "algorithm.prior_pull_course_lead",
        "is the lead of the pull's law, which is off: set algorithm.prior=clos and "
        "algorithm.prior_pull > 0",
    )
    check(
        a.actor_spatial_sigma > 0,
        "algorithm.actor_spatial_sigma",
        f"must be > 0 (in obs scales), got {a.actor_spatial_sigma}",
    )
    check(0 <= a.gamma < 1, "algorithm.gamma", f"must be in [0, 1), got {a.gamma}")
    for k in ("actor_lr", "critic_lr"):
        check(getattr(a, k) > 0, f"algorithm.{k}", f"must be > 0, got {getattr(a, k)}")
    check(a.batch_size >= 1, "algorithm.batch_size", f"must be >= 1, got {a.batch_size}")
    check(
        a.buffer_size >= a.batch_size,
        "algorithm.buffer_size",
        f"must be >= algorithm.batch_size, got {a.buffer_size}",
    )
    check(
        len(a.pf_obs_scale) == 6 and all(x > 0 for x in a.pf_obs_scale),
        "algorithm.pf_obs_scale",
        "must be 6 numbers > 0",
    )
    check(a.pf_int_scale > 0, "algorithm.pf_int_scale", f"must be > 0, got {a.pf_int_scale}")
    check(b.num_envs >= 1, "budget.num_envs", f"must be >= 1, got {b.num_envs}")
    check(b.n_step >= 1, "budget.n_step", f"must be >= 1, got {b.n_step}")
    check(
        b.updates_per_step >= 0,
        "budget.updates_per_step",
        f"must be >= 0, got {b.updates_per_step}",
    )
    fu = b.get("formation_updates_per_step")
    check(
        fu is None or fu >= 0,
        "budget.formation_updates_per_step",
        f"must be >= 0 or null, got {fu}",
    )
    check(
        c.live_eval.points >= 1,
        "live_eval.points",
        f"must be >= 1 evaluation per stage, got {c.live_eval.points}",
    )
    check(
        c.live_eval.episodes >= 0, "live_eval.episodes", f"must be >= 0, got {c.live_eval.episodes}"
    )
    for k in (
        "pf_frames",
        "pf_transfer_frames",
        "formation_frames",
        "checkpoint_every_frames",
        "validation_every_frames",
        "validation_episodes",
    ):
        check(getattr(b, k) > 0, f"budget.{k}", f"must be > 0, got {getattr(b, k)}")
    check(
        0 <= b.validation_min_converged <= 1,
        "budget.validation_min_converged",
        f"is a fraction of the validation episodes, in [0, 1], got {b.validation_min_converged}",
    )
    check(
        b.validation_max_median_rmse > 0,
        "budget.validation_max_median_rmse",
        f"must be > 0 (m), got {b.validation_max_median_rmse}",
    )
    check(
        len(c.curriculum.stages) > 0,
        "curriculum.stages",
        "is empty: choose an experiment, e.g. +experiment=pf_target",
    )
    seen, pf_seen = [], False
    for i, st in enumerate(c.curriculum.stages):
        key = f"curriculum.stages[{i}]"
        check(st.task in TASKS, f"{key}.task", f"must be one of {TASKS}, got {st.task!r}")
        check(st.name not in seen, f"{key}.name", f"{st.name!r} appears twice")
        bad_width = sigma_y_error(st.reward.sigma_y)
        check(bad_width is None, f"{key}.reward.sigma_y", str(bad_width))
        check(
            st.select in SELECT,
            f"{key}.select",
            f"must be one of {', '.join(SELECT)}, got {st.select!r}",
        )
        check(
            st.select not in ("best_converged", "best_smooth") or st.task == "path_following",
            f"{key}.select",
            f"{st.select} judges path following, not a {st.task} stage",
        )
        if st.init_from is not None and not str(st.init_from).endswith(".pt"):
            check(
                st.init_from in seen,
                f"{key}.init_from",
                f"{st.init_from!r} is not an earlier stage ({seen}) nor a .pt file",
            )
        if st.task == "formation":
            check(
                pf_seen or c.curriculum.pf_checkpoint is not None,
                f"{key}",
                "a formation stage needs a PFACN: put a path_following stage before it, "
                "or set curriculum.pf_checkpoint=PATH",
            )
        pf_seen = pf_seen or st.task == "path_following"
        seen.append(st.name)
    validate_train_env(c.env)
    for i, st in enumerate(c.curriculum.stages):
        changes = st.get("env") or {}
        key = f"curriculum.stages[{i}].env"
        for k in changes:
            check(k in c.env, f"{key}.{k}", f"is not a key of env ({', '.join(c.env)})")
        if changes:
            from usv_marl.episodes import merge_env

            e = merge_env(c.env, changes)
            validate_train_env(e, key, st.task)
    _validate_stage_algorithms(c)


# the algorithm keys that shape the networks a transferred stage (init_from) takes over
NETWORK_KEYS = (
    "name",
    "hidden",
    "actor_hidden",
    "critic_layer_norm",
    "critic_previous_action",
    "pf_features",
    "pf_mirror_odd",
)


def _validate_stage_algorithms(c) -> None:
    """Each stage's own algorithm changes (``curriculum.stages[N].algorithm``): keys of
    ``algorithm``, none of NETWORK_KEYS in a transferred stage, and the whole config valid with
    them merged in (a bad value is named under the stage's key)."""
    stages = c.curriculum.stages
    for i, st in enumerate(stages):
        changes = dict(st.get("algorithm") or {})
        key = f"curriculum.stages[{i}].algorithm"
        for k in changes:
            check(
                k in c.algorithm,
                f"{key}.{k}",
                f"is not a key of algorithm ({', '.join(c.algorithm)})",
            )
            check(
                st.init_from is None or k not in NETWORK_KEYS,
                f"{key}.{k}",
                f"changes the networks that {st.init_from!r} (init_from) hands on; set it in "
                "algorithm for every stage",
            )
        if not changes:
            continue
        for k, v in changes.items():  # a value of the wrong type, named by its key
            try:
                OmegaConf.merge(c.algorithm, {k: v})
            except OmegaConfBaseException as e:
                msg = str(e).splitlines()[0]
                raise ConfigError(f"{key}.{k}: {msg}") from None
        merged = c.copy()
        with open_dict(merged):
            merged.algorithm = OmegaConf.merge(c.algorithm, changes)
            for other in merged.curriculum.stages:
                other.algorithm = {}
        try:
            validate_train(merged)
        except ConfigError as e:
            msg = str(e)
            raise ConfigError(
                f"curriculum.stages[{i}].{msg}" if msg.startswith("algorithm.") else msg
            ) from None


def validate_train_env(e, key: str = "env", task: str = "path_following") -> None:
    """A training distribution (``env``, or a stage's env with its changes merged in) for a
    stage of ``task`` (a formation stage's random routes must leave room for its offsets)."""
    for k in (
        "random_speed",
        "random_y_e",
        "random_psi_deg",
        "random_path_angle_deg",
        "random_time_offset",
    ):
        v = list(getattr(e, k))
        check(
            len(v) == 2 and v[0] <= v[1],
            f"{key}.{k}",
            f"must be [low, high] with low <= high, got {v}",
        )
    check(e.random_speed[0] >= 0, f"{key}.random_speed", "speeds must be >= 0")
    _check_heading_hold(e.get("heading_hold_speed"), f"{key}.heading_hold_speed")
    if e.get("random_disturbance_scale") is not None:
        bad_gain = gain_range_error(e.random_disturbance_scale)
        check(bad_gain is None, f"{key}.random_disturbance_scale", str(bad_gain))
    if e.random_start_delay is not None:
        v = list(e.random_start_delay)
        check(
            len(v) == 2 and 0 <= v[0] <= v[1],
            f"{key}.random_start_delay",
            f"must be null or [low, high] with 0 <= low <= high (s), got {v}",
        )
    check(e.path_length > 0, f"{key}.path_length", f"must be > 0 m, got {e.path_length}")
    if e.random_path_length is not None:
        v = list(e.random_path_length)
        check(
            len(v) == 2 and 0 < v[0] <= v[1],
            f"{key}.random_path_length",
            f"must be null or [low, high] with 0 < low <= high (m), got {v}",
        )
    check(e.max_steps >= 1, f"{key}.max_steps", f"must be >= 1, got {e.max_steps}")
    check(
        e.acceptance_radius > 0,
        f"{key}.acceptance_radius",
        f"must be > 0 m, got {e.acceptance_radius}",
    )
    if e.random_route is not None:
        from usv_marl.envs.fleet import check_random_route

        try:
            offsets = [float(f["offset"]) for f in e.formation_followers]
            check_random_route(dict(e.random_route), float(e.acceptance_radius), task, offsets)
        except ValueError as err:
            raise ConfigError(f"{key}.{err}") from None

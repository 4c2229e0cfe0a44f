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
from typing import Any, Optional

import torch
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, OmegaConf

from usv_marl.vessel import CyberShip2


class ConfigError(ValueError):
    """A config value out of its allowed range; the message names the key."""


def check(cond: bool, key: str, msg: str) -> None:
    if not cond:
        raise ConfigError(f"{key}: {msg}")


def _finite(x) -> bool:
    try:
        return math.isfinite(float(x))
    except (TypeError, ValueError):
        return False


# ---------------------------------------------------------------------------- schemas
@dataclass
class VesselConfig:
    """conf/vessel: hydrodynamic model and actuator limits delta(tau)."""

    name: str = "cybership2"
    model: CyberShip2 = field(default_factory=CyberShip2)
    tau_u_max: float = 30.0  # N
    tau_r_max: float = 5.0  # N m


@dataclass
class SimConfig:
    """conf/sim: integration of eq. (1)."""

    dt: float = 0.05  # control period, s
    substeps: int = 1
    method: str = "rk4"  # rk4 | euler
    dtype: str = "float32"  # float32 | float64
    device: str = "cpu"
    compile: bool = False  # torch.compile the closed-loop step
    check_finite: bool = False  # raise at the step that produced a NaN/inf state


@dataclass
class ControllerConfig:
    """conf/controller: the low-level controller (``rbf`` eqs. (3)-(4), or ``pid``)."""

    name: str = "rbf"
    # RBF-NN (eqs. (3)-(4)); letter's values
    nodes: int = 11
    gamma1: float = 4.0
    gamma3: float = 4.0
    kappa1: float = 0.003
    kappa3: float = 0.5
    K1: float = 2.0
    K3: float = 10.0
    alpha1: float = 5.0
    alpha3: float = 5.0
    mu_u: float = 20.0
    mu_r: float = 20.0
    width: float = 1.0
    u_range: list = field(default_factory=lambda: [0.0, 2.0])
    v_range: list = field(default_factory=lambda: [-0.5, 0.5])
    r_range: list = field(default_factory=lambda: [-0.5, 0.5])
    adapt: bool = True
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
    # reference filter for u_d_dot, r_d_dot (both controllers)
    filter_T_u: float = 0.5
    filter_T_r: float = 0.1


@dataclass
class GuidanceConfig:
    """conf/guidance: the law producing r_d (los, plos, ilos, alos; ddpg later)."""

    name: str = "los"
    k_psi: float = 1.0  # heading gain of the shared psi_d -> r_d conversion, 1/s
    r_max: float = 0.5  # |r_d| bound, rad/s
    delta: float = 5.0  # look-ahead distance Delta, m (los, ilos, alos)
    kappa: float = 0.2  # ILOS integral gain
    gamma: float = 0.005  # ALOS adaptation gain
    k1: float = 0.9  # PLOS
    k2: float = 0.18  # PLOS
    checkpoint: Optional[str] = None  # ddpg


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
class ScenarioConfig:
    """conf/scenario: one path-following scenario (``paper_pf``)."""

    name: str = "paper_pf"
    task: str = "path_following"
    path: PathConfig = field(default_factory=PathConfig)
    initial_pose: list = field(default_factory=lambda: [0.0, -10.0, 0.0])  # x, y (m), psi (deg)
    initial_velocity: list = field(default_factory=lambda: [0.0, 0.0, 0.0])  # u, v (m/s), r (rad/s)
    speed: float = 1.0  # u_d, m/s
    duration: float = 60.0  # s
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)
    uncertainty: UncertaintyConfig = field(default_factory=UncertaintyConfig)


@dataclass
class EvaluateConfig:
    """Primary config of ``python -m usv_marl.evaluate`` (conf/evaluate.yaml)."""

    vessel: VesselConfig = MISSING
    sim: SimConfig = MISSING
    controller: ControllerConfig = MISSING
    guidance: GuidanceConfig = MISSING
    scenario: ScenarioConfig = MISSING
    seed: int = 0
    figures: bool = True
    threads: int = 0  # torch threads, 0 = leave torch's default


def register_configs() -> None:
    cs = ConfigStore.instance()
    cs.store(group="vessel", name="vessel_schema", node=VesselConfig)
    cs.store(group="sim", name="sim_schema", node=SimConfig)
    cs.store(group="controller", name="controller_schema", node=ControllerConfig)
    cs.store(group="guidance", name="guidance_schema", node=GuidanceConfig)
    cs.store(group="scenario", name="pf_scenario_schema", node=ScenarioConfig)
    cs.store(name="evaluate_schema", node=EvaluateConfig)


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


def validate_sim(c) -> None:
    check(_finite(c.dt) and c.dt > 0, "sim.dt", f"must be a finite number > 0 s, got {c.dt}")
    check(c.substeps >= 1, "sim.substeps", f"must be >= 1, got {c.substeps}")
    check(c.method in KNOWN_METHODS, "sim.method", f"must be one of {KNOWN_METHODS}, got {c.method!r}")
    check(c.dtype in KNOWN_DTYPES, "sim.dtype", f"must be one of {KNOWN_DTYPES}, got {c.dtype!r}")
    if str(c.device).startswith("cuda"):
        check(torch.cuda.is_available(), "sim.device", f"{c.device!r} asked for but CUDA is not available")


def validate_controller(c) -> None:
    check(c.name in KNOWN_CONTROLLERS, "controller.name", f"must be one of {KNOWN_CONTROLLERS}, got {c.name!r}")
    check(c.adaptation_error in ("compensated", "tracking"), "controller.adaptation_error",
          f"must be 'compensated' or 'tracking', got {c.adaptation_error!r}")  # fmt: skip
    check(c.nodes >= 1, "controller.nodes", f"must be >= 1 RBF node, got {c.nodes}")
    for k in ("gamma1", "gamma3", "kappa1", "kappa3", "alpha1", "alpha3", "mu_u", "mu_r", "filter_T_u", "filter_T_r"):
        check(getattr(c, k) >= 0, f"controller.{k}", f"must be >= 0, got {getattr(c, k)}")
    for k in ("K1", "K3", "width"):
        check(getattr(c, k) > 0, f"controller.{k}", f"must be > 0, got {getattr(c, k)}")
    for k in ("u_range", "v_range", "r_range"):
        v = list(getattr(c, k))
        check(len(v) == 2 and v[0] < v[1], f"controller.{k}", f"must be [low, high] with low < high, got {v}")


def validate_guidance(c) -> None:
    check(c.r_max > 0, "guidance.r_max", f"must be > 0 rad/s, got {c.r_max}")
    check(c.k_psi > 0, "guidance.k_psi", f"must be > 0 1/s, got {c.k_psi}")
    check(c.delta > 0, "guidance.delta", f"must be > 0 m, got {c.delta}")
    check(c.k1 > 0, "guidance.k1", f"must be > 0, got {c.k1}")


def _point(v, key: str, n: int = 2) -> list[float]:
    v = list(v) if v is not None else []
    check(len(v) == n and all(_finite(a) for a in v), key, f"must be {n} finite numbers, got {v}")
    return [float(a) for a in v]


def validate_pf_scenario(c) -> None:
    s = _point(c.path.start, "scenario.path.start")
    e = _point(c.path.end, "scenario.path.end")
    check(math.hypot(e[0] - s[0], e[1] - s[1]) > 1e-6, "scenario.path", f"start equals end ({s}): a path needs two distinct points")
    _point(c.initial_pose, "scenario.initial_pose", 3)
    _point(c.initial_velocity, "scenario.initial_velocity", 3)
    check(_finite(c.duration) and c.duration > 0, "scenario.duration", f"must be a finite number > 0 s, got {c.duration}")
    check(_finite(c.speed) and c.speed >= 0, "scenario.speed", f"must be a finite number >= 0 m/s, got {c.speed}")
    check(c.disturbance.scale >= 0, "scenario.disturbance.scale", f"must be >= 0, got {c.disturbance.scale}")
    check(c.uncertainty.scale >= 0, "scenario.uncertainty.scale", f"must be >= 0, got {c.uncertainty.scale}")


def to_object(cfg: Any, cls):
    """A DictConfig (or dataclass) as an instance of the schema dataclass ``cls``."""
    if isinstance(cfg, cls):
        return cfg
    if isinstance(cfg, DictConfig):
        return OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(cls), cfg))
    return OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(cls), OmegaConf.create(cfg)))

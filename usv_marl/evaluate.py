"""``python -m usv_marl.evaluate scenario=paper_pf guidance=los``: run one scenario.

Writes into the Hydra run directory (``hydra.run.dir=DIR`` chooses it):
``metrics.json``, ``timeseries.npz`` and ``timeseries.csv``, and PNG figures; prints the
path of ``metrics.json``. ``-m`` sweeps, e.g. ``guidance=los,plos,ilos,alos,clos``.
"""

from __future__ import annotations

import json
from pathlib import Path

import hydra
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from usv_marl.cli import check_finite_metrics, guarded
from usv_marl.config import (
    ConfigError,
    check,
    check_complete,
    register_configs,
    validate_closed_loop,
    validate_controller,
    validate_guidance,
    validate_pf_scenario,
    validate_sim,
    validate_vessel,
)
from usv_marl.guidance import GUIDANCE_LAWS, make_guidance
from usv_marl.metrics import pf_metrics, route_metrics, take
from usv_marl.rollout import BaselineGuidance, Plant, pose_from_config, simulate_route
from usv_marl.route import as_waypoints, turn_angles

register_configs()


def make_pf_guidance(cfg):
    """The guidance policy named by ``cfg.guidance.name``."""
    name = cfg.guidance.name
    if name in GUIDANCE_LAWS:
        return BaselineGuidance(make_guidance(cfg.guidance))
    if name == "ddpg":
        from usv_marl.agents.actor_guidance import load_pf_guidance

        return load_pf_guidance(
            cfg.guidance.checkpoint, cfg.guidance.ensemble, cfg.guidance.ensemble_reduce
        )
    raise ConfigError(
        f"guidance.name: unknown guidance {name!r} (known: {', '.join([*GUIDANCE_LAWS, 'ddpg'])})"
    )


def measurement_noise(sc) -> tuple[float, float, int] | None:
    """(y_e_std, psi_std [rad], seed) of ``scenario.measurement_noise``, or None."""
    n = sc.get("measurement_noise")
    if n is None or (n.y_e_std == 0 and n.psi_std_deg == 0):
        return None
    return float(n.y_e_std), float(np.deg2rad(n.psi_std_deg)), int(n.seed)


def validate(cfg) -> None:
    check_complete(cfg)
    validate_vessel(cfg.vessel)
    validate_sim(cfg.sim)
    validate_controller(cfg.controller)
    validate_closed_loop(cfg.sim, cfg.controller)
    validate_guidance(cfg.guidance)
    validate_pf_scenario(cfg.scenario)
    check(
        cfg.scenario.duration >= cfg.sim.dt,
        "scenario.duration",
        f"{cfg.scenario.duration} s is shorter than one control period (sim.dt = {cfg.sim.dt} s)",
    )


def run_formation(cfg: DictConfig, out_dir: Path) -> dict:
    """The formation scenario: PFACN headings, FACN speeds (with or without eq. (5))."""
    from usv_marl.agents.actor_guidance import (
        FACN_PATH,
        MAKE_FACN,
        ActorHeading,
        FACNSpeed,
        load_pf_guidance,
    )
    from usv_marl.agents.checkpoint import load_actor
    from usv_marl.config import validate_formation_scenario
    from usv_marl.formation import formation_metrics, plot_formation, simulate_formation

    check_complete(cfg)
    validate_vessel(cfg.vessel)
    validate_sim(cfg.sim)
    validate_controller(cfg.controller)
    validate_closed_loop(cfg.sim, cfg.controller)
    validate_guidance(cfg.guidance)
    validate_formation_scenario(cfg.scenario)
    torch.manual_seed(cfg.seed)
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    f = cfg.formation
    if f.heading == "ddpg":
        # else the shipped PFACN
        g = make_pf_guidance(cfg) if cfg.guidance.name == "ddpg" else load_pf_guidance()
        heading = ActorHeading(g.actor, g.integral)
    elif f.heading in GUIDANCE_LAWS:
        heading = f.heading
    else:
        raise ConfigError(
            f"formation.heading: unknown {f.heading!r} (known: ddpg, {', '.join(GUIDANCE_LAWS)})"
        )
    facn_path = Path(f.facn_checkpoint) if f.facn_checkpoint else FACN_PATH
    facn, _ = load_actor(
        facn_path,
        "formation",
        2,
        MAKE_FACN if not f.facn_checkpoint else "python -m usv_marl.train +experiment=formation",
    )
    frames: list = []
    # steps per GIF frame
    every = 0 if not cfg.figures else (120 if cfg.scenario.get("route") is not None else 20)
    plant = (cfg.sim, cfg.vessel, cfg.controller)
    damping = bool(f.potential) and bool(f.potential_damping)
    s = simulate_formation(
        cfg.scenario,
        plant,
        FACNSpeed(facn),
        heading,
        bool(f.potential),
        every,
        frames=frames,
        damping=damping,
    )
    metrics = formation_metrics(s, cfg.scenario)
    if cfg.scenario.get("route") is not None:
        from usv_marl.formation import survey_metrics

        survey = survey_metrics(
            s, cfg.sim.dt, turn_angles(as_waypoints(cfg.scenario.route.waypoints)).numpy()
        )
        for mine, theirs in zip(metrics["followers"], survey.pop("followers")):
            mine.update(theirs)
        metrics.update(survey)
    metrics.update(
        scenario=cfg.scenario.name,
        potential=bool(f.potential),
        potential_damping=damping,
        heading=f.heading,
        config=OmegaConf.to_container(cfg, resolve=True),
    )
    check_finite_metrics(metrics)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2))
    np.savez_compressed(out_dir / "timeseries.npz", **s)
    if cfg.figures:
        from usv_marl.envs.render import save_gif

        b = cfg.scenario.leader_burst
        name = "fig5_formation.png" if f.potential else "fig4_facn_only.png"
        law = "damped eq. (5)" if damping else "potential (eq. 5)"
        title = f"{cfg.scenario.name}: FACN {'+ ' + law if f.potential else 'alone'}"
        plot_formation(s, out_dir / name, title, None if b is None else (b.start, b.end))
        if frames:
            save_gif(frames, out_dir / "fleet.gif", fps=10)
    return metrics


def run(cfg: DictConfig, out_dir: Path) -> dict:
    """Evaluate ``cfg`` and write its artefacts into ``out_dir``; returns the metrics."""
    if cfg.scenario.task == "formation":
        return run_formation(cfg, out_dir)
    validate(cfg)
    torch.manual_seed(cfg.seed)
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    sc = cfg.scenario
    route = sc.get("route")
    # a path is the route of two waypoints, run without leg switching (radius None)
    if route is not None:
        waypoints = as_waypoints(route.waypoints)
        radius, switching = float(route.acceptance_radius), route.switching
    else:
        waypoints = torch.tensor([list(sc.path.start), list(sc.path.end)])
        radius, switching = None, "circle"
    series = simulate_route(
        Plant.of(cfg),
        make_pf_guidance(cfg),
        waypoints,
        waypoints.shape[0] - 2,
        radius,
        switching,
        pose_from_config(sc.initial_pose),
        sc.speed,
        sc.duration,
        tuple(sc.initial_velocity),
        noise=measurement_noise(sc),
        time_offset=float(sc.disturbance.time_offset),
        stop_when_completed=route is not None,
    )
    s = take(series, 0)
    metrics = pf_metrics(s, cfg.sim.dt)
    if route is not None:
        metrics.update(route_metrics(s, turn_angles(waypoints).numpy(), cfg.sim.dt))
    metrics["guidance"] = cfg.guidance.name
    metrics["controller"] = cfg.controller.name
    metrics["scenario"] = sc.name
    metrics["config"] = OmegaConf.to_container(cfg, resolve=True)
    check_finite_metrics(metrics)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2))
    np.savez_compressed(out_dir / "timeseries.npz", **s)
    cols = [k for k, v in s.items() if np.ndim(v) == 1]
    np.savetxt(
        out_dir / "timeseries.csv",
        np.stack([s[k] for k in cols], 1),
        delimiter=",",
        header=",".join(cols),
        comments="",
    )
    if cfg.figures:
        from usv_marl.plotting import plot_route_run

        title = f"{sc.name}: {cfg.guidance.name} + {cfg.controller.name}"
        if route is None:
            plot_route_run(s, waypoints.tolist(), None, out_dir / "pf_run.png", title)
        else:
            from usv_marl.envs.render import frames_of_series, save_gif

            plot_route_run(s, waypoints.tolist(), radius, out_dir / "route_run.png", title)
            frames = frames_of_series(
                s, waypoints.double().numpy()[None], ["vessel"], every=40, title=sc.name
            )
            save_gif(frames, out_dir / "fleet.gif", fps=10)
    return metrics


def job(cfg: DictConfig, out: Path) -> dict | None:
    """What ``main`` runs: ``run``, with every way it can fail turned into one line and an exit
    status (or, in a multirun, failed.json and None; usv_marl/cli.py)."""
    return guarded("usv_marl.evaluate", lambda: run(cfg, out), out)


@hydra.main(config_path="../conf", config_name="evaluate", version_base="1.3")
def main(cfg: DictConfig) -> float:
    out = Path(HydraConfig.get().runtime.output_dir)
    m = job(cfg, out)
    if m is None:  # a failed job of a multirun (failed.json says why)
        return float("nan")
    print(out / "metrics.json")
    value = m.get("cross_track_rmse_after_25s", m.get("formation_time_s"))
    return float("nan") if value is None else float(value)


if __name__ == "__main__":
    main()

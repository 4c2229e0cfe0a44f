"""``python -m usv_marl.evaluate scenario=paper_pf guidance=los``: run one scenario.

Writes into the Hydra run directory (``hydra.run.dir=DIR`` chooses it):
``metrics.json``, ``timeseries.npz`` and ``timeseries.csv``, and PNG figures; prints the
path of ``metrics.json``. ``-m`` sweeps, e.g. ``guidance=los,plos,ilos,alos``.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import hydra
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from usv_marl.agents.checkpoint import CheckpointError
from usv_marl.config import (
    ConfigError,
    register_configs,
    validate_controller,
    validate_guidance,
    validate_pf_scenario,
    validate_sim,
    validate_vessel,
)
from usv_marl.core import make_core
from usv_marl.evaluation import BaselineGuidance, pf_metrics, pose_from_config, simulate_pf, take
from usv_marl.guidance import GUIDANCE_LAWS, make_guidance

register_configs()


def make_pf_guidance(cfg):
    """The guidance policy named by ``cfg.guidance.name``."""
    name = cfg.guidance.name
    if name in GUIDANCE_LAWS:
        return BaselineGuidance(make_guidance(cfg.guidance))
    if name == "ddpg":
        from usv_marl.agents.guidance import load_pf_guidance

        return load_pf_guidance(cfg.guidance.checkpoint)
    raise ConfigError(f"guidance.name: unknown guidance {name!r} (known: {', '.join([*GUIDANCE_LAWS, 'ddpg'])})")


def validate(cfg) -> None:
    validate_vessel(cfg.vessel)
    validate_sim(cfg.sim)
    validate_controller(cfg.controller)
    validate_guidance(cfg.guidance)
    validate_pf_scenario(cfg.scenario)


def run(cfg: DictConfig, out_dir: Path) -> dict:
    """Evaluate ``cfg`` and write its artefacts into ``out_dir``; returns the metrics."""
    validate(cfg)
    torch.manual_seed(cfg.seed)
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    sc = cfg.scenario
    core = make_core(cfg.vessel, cfg.controller, cfg.sim, (1,), sc.disturbance, sc.uncertainty)
    core.forces.time_offset = float(sc.disturbance.time_offset)
    guidance = make_pf_guidance(cfg)
    series = simulate_pf(
        core, guidance, torch.tensor(list(sc.path.start)), torch.tensor(list(sc.path.end)),
        pose_from_config(sc.initial_pose), sc.speed, sc.duration, tuple(sc.initial_velocity),
    )  # fmt: skip
    s = take(series, 0)
    metrics = pf_metrics(s, cfg.sim.dt)
    metrics["guidance"] = cfg.guidance.name
    metrics["controller"] = cfg.controller.name
    metrics["scenario"] = sc.name
    metrics["config"] = OmegaConf.to_container(cfg, resolve=True)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2))
    np.savez_compressed(out_dir / "timeseries.npz", **s)
    cols = [k for k, v in s.items() if np.ndim(v) == 1]
    np.savetxt(out_dir / "timeseries.csv", np.stack([s[k] for k in cols], 1), delimiter=",", header=",".join(cols), comments="")
    if cfg.figures:
        from usv_marl.plotting import plot_pf_run

        title = f"{sc.name}: {cfg.guidance.name} + {cfg.controller.name}"
        plot_pf_run(s, list(sc.path.start), list(sc.path.end), out_dir / "pf_run.png", title)
    return metrics


@hydra.main(config_path="../conf", config_name="evaluate", version_base="1.3")
def main(cfg: DictConfig) -> float:
    try:
        out = Path(HydraConfig.get().runtime.output_dir)
        m = run(cfg, out)
    except ConfigError as e:
        print(f"usv_marl.evaluate: invalid config: {e}", file=sys.stderr)
        sys.exit(2)
    except CheckpointError as e:
        print(f"usv_marl.evaluate: {e}", file=sys.stderr)
        sys.exit(2)
    print(out / "metrics.json")
    return float(m["cross_track_rmse_after_25s"])


if __name__ == "__main__":
    main()

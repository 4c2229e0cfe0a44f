"""What the study scripts of ``experiments/`` share: training seeds as one multirun, episodes
of the training distribution, one law on a batch of them, the plug-and-play fleets, and a FACN
on episodes of its training distribution.

``make reproduce``, ``make reproduce-pf``, ``make reproduce-formation`` and ``make pretrained``
import these instead of each other, so a study is one script and these are its builders.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from hydra import compose
from omegaconf import OmegaConf

from usv_marl.episodes import draw_pf_episodes
from usv_marl.evaluate import make_pf_guidance
from usv_marl.metrics import pf_episodes_summary
from usv_marl.provenance import REPO_ROOT
from usv_marl.rewards import DEG
from usv_marl.rollout import Plant, simulate_pf

CONF_DIR = REPO_ROOT / "conf"

# The plug-and-play fleets of make reproduce-formation (scenario overrides of paper_formation).
FLEETS = {
    "paper (2 followers)": [],
    "4 followers, +-60/+-120 deg, offsets 10/20 m": [
        "scenario.followers=[{offset: 10, alpha_d_deg: 60, start_along: 5},"
        "{offset: -10, alpha_d_deg: -60, start_along: -5},"
        "{offset: 20, alpha_d_deg: 120, start_along: -5},"
        "{offset: -20, alpha_d_deg: -120, start_along: 5}]"
    ],
    "6 followers, two rows and slots behind (+-135 deg)": [
        "scenario.followers=[{offset: 10, alpha_d_deg: 90, start_along: 10},"
        "{offset: -10, alpha_d_deg: -90, start_along: -10},"
        "{offset: 20, alpha_d_deg: 60, start_along: 0},"
        "{offset: -20, alpha_d_deg: -60, start_along: 0},"
        "{offset: 10, alpha_d_deg: 135, start_along: -5},"
        "{offset: -10, alpha_d_deg: -135, start_along: 5}]"
    ],
}


def sh(cmd: list[str]) -> None:
    """Run ``cmd`` from the repository root, echoed; a failure stops the study."""
    print("+", " ".join(cmd), flush=True)
    env = {**os.environ, "PYTHONPATH": str(REPO_ROOT)}
    subprocess.run(cmd, cwd=REPO_ROOT, check=True, env=env)


def train_seeds(
    seeds: Sequence[int],
    jobs: int,
    runs: Path,
    sweep: Path,
    extra: Sequence[str],
    experiment: str = "formation",
) -> dict[int, dict]:
    """The curriculum ``experiment`` for every seed (one Hydra multirun, ``jobs`` at a time on
    the joblib launcher with one thread each unless ``extra`` sets ``threads``); returns
    {seed: train_summary}, each with the multirun's wall-clock as ``sweep_wall_s``."""
    cmd = [
        sys.executable,
        "-m",
        "usv_marl.train",
        "-m",
        f"+experiment={experiment}",
        f"seed={','.join(map(str, seeds))}",
        f"runs_dir={runs}",
        f"hydra.sweep.dir={sweep}",
        "progress=false",
        *extra,
    ]
    if jobs > 1:
        cmd += ["hydra/launcher=joblib", f"hydra.launcher.n_jobs={jobs}"]
        cmd += [] if any(x.startswith("threads=") for x in extra) else ["threads=1"]
    t0 = time.perf_counter()
    sh(cmd)
    wall = time.perf_counter() - t0
    out = {}
    for f in sweep.glob("*/train_summary.json"):
        seed = int(OmegaConf.load(f.parent / ".hydra" / "config.yaml").seed)
        out[seed] = json.loads(f.read_text())
    missing = set(seeds) - set(out)
    if missing:
        raise SystemExit(f"no train_summary.json for seeds {sorted(missing)} under {sweep}")
    for s in out.values():
        s["sweep_wall_s"] = wall
    return out


def training_episodes(
    n: int, seed: int, path_length: float = 150.0, train_overrides: Sequence[str] = ()
) -> dict:
    """``n`` episodes of the PFACN's training distribution (inside a Hydra config context): the
    default one, or the one the ``env.*`` keys of ``train_overrides`` make."""
    env = [o for o in train_overrides if o.lstrip("+~").startswith("env.")]
    return draw_pf_episodes(
        compose("train", overrides=["+experiment=pf_target", *env]), n, seed, path_length
    )


def formation_episodes(
    pf_checkpoint: str,
    facn_checkpoint: str,
    n: int,
    seed: int,
    potential: bool,
    damping: bool,
    train_overrides: Sequence[str] = ("+experiment=guided",),
) -> tuple[np.ndarray, float]:
    """(alpha_e, dt): alpha_e (T, n, N), rad, of every follower over ``n`` episodes of a formation stage's
    training distribution (inside a Hydra config context; the last stage of the curriculum that
    ``train_overrides`` make, by default the guided recipe's), drawn with their own ``seed``:
    the FACN ``facn_checkpoint`` with the PFACN ``pf_checkpoint`` steering every vehicle, eq. (5)
    applied with ``potential`` (damped with ``damping``, docs/model.md "A damped eq. (5)")."""
    import torch

    from usv_marl.agents.actor_guidance import load_pf_heading
    from usv_marl.agents.checkpoint import load_actor
    from usv_marl.episodes import make_train_env, rollout_steps, with_stage

    switches = [
        f"env.formation_potential={str(bool(potential)).lower()}",
        f"env.formation_potential_damping={str(bool(damping)).lower()}",
    ]
    cfg = compose("train", overrides=[*train_overrides, *switches])
    stage = cfg.curriculum.stages[-1]
    if stage.task != "formation":
        raise ValueError(
            f"formation_episodes: the last stage of {train_overrides} is not formation"
        )
    cfg = with_stage(cfg, stage)
    heading = load_pf_heading(pf_checkpoint, cfg.device)
    env = make_train_env(cfg, "formation", stage.reward, int(seed), heading, num_envs=int(n))
    facn, _ = load_actor(
        facn_checkpoint, "formation", env.observation_spec["follower", "observation"].shape[-1]
    )
    with torch.no_grad():
        rows = [
            td["next", "follower", "info", "alpha_e"].reshape(int(n), -1).clone()
            for td in rollout_steps(env, facn, "follower", int(cfg.env.max_steps))
        ]
    # the info holds alpha_e in degrees
    return torch.stack(rows).double().numpy() / DEG, float(cfg.sim.dt)


def distribution_run(overrides: Sequence[str], ep: dict, duration: float = 60.0) -> dict:
    """One guidance law (``evaluate`` overrides) on every episode of ``ep``, batched in one run,
    under the disturbance and model uncertainty of the evaluation scenario (``paper_pf``: both on,
    as in the default training env); each vessel's own phase of omega(t) and initial state come
    from ``ep``, so ``scenario.disturbance.time_offset`` and ``scenario.initial_*`` do not apply."""
    cfg = compose("evaluate", overrides=["scenario=paper_pf", "figures=false", *overrides])
    s = simulate_pf(
        Plant.of(cfg),
        make_pf_guidance(cfg),
        ep["start"],
        ep["end"],
        ep["pose"],
        ep["speed"],
        duration,
        time_offset=ep["time_offset"],
    )
    return pf_episodes_summary(s, cfg.sim.dt)

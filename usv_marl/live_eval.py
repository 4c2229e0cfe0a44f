"""How a training stage judges its deterministic actor while it trains.

* The **live evaluation** (``PFLiveEval``, ``FormationLiveEval``), ``live_eval.points`` times
  per stage, the last at its end (its metrics are the stage's ``metrics.json``). Path
  following: one batched ``simulate_pf`` on the batched core, row 0 the evaluation scenario
  (``cfg.scenario``, ``paper_pf`` by default) and the other rows ``live_eval.episodes`` fixed
  episodes of the training distribution (``draw_pf_episodes`` with ``live_eval.seed``, paths of
  150 m, at rest, with their own phase of omega(t)), all for ``scenario.duration`` and under the
  scenario's disturbance and uncertainty switches (both on in ``paper_pf``, as in training). It reports
  the scenario's ``pf_metrics`` and how many of the episodes converge (|y_e| < 0.5 m held from
  40 s at the latest, or to the end of a shorter run). Formation: the FACN alone (no potential)
  on ``cfg.eval_formation`` with ``FleetTask``, with the formation and recovery times and the
  mean |alpha_e| after 15 s. Neither touches the global torch RNG, so how often they run never
  changes what a stage learns.
* The **validation** of ``select: best`` and ``best_converged`` (``validate_actor``): the mean
  return under the stage's reward, or how many converge, on held-out episodes of the training
  distribution.
"""

from __future__ import annotations

import numpy as np
import torch
from omegaconf import OmegaConf

from usv_marl.agents.actor_guidance import ActorGuidance
from usv_marl.config import TASK_GROUP
from usv_marl.episodes import (
    draw_pf_episodes,
    make_train_env,
    pf_integral,
    rollout_steps,
    with_stage,
)
from usv_marl.metrics import pf_episodes_summary, pf_metrics, take
from usv_marl.rewards import DEG
from usv_marl.rollout import Plant, pose_from_config, simulate_pf

# the training-distribution episodes of the live evaluation run on paths of at least this length
# (m; longer when the fastest training speed would reach the end within the scenario's duration)
LIVE_PATH_LENGTH = 150.0


class PFLiveEval:
    """The evaluation scenario and ``live_eval.episodes`` training-distribution episodes as one
    batch of the core, built once per stage; ``__call__(actor)`` runs them all."""

    def __init__(self, cfg):
        sc, le = cfg.scenario, cfg.live_eval
        self.dt, self.duration, self.integral = (
            float(cfg.sim.dt),
            float(sc.duration),
            pf_integral(cfg),
        )
        n = int(le.episodes)
        # long enough that the fastest training speed stays short of the end for the whole run
        length = max(LIVE_PATH_LENGTH, 1.1 * float(cfg.env.random_speed[1]) * float(sc.duration))
        ep = draw_pf_episodes(cfg, n, int(le.seed), length) if n else None

        def rows(first, drawn):  # the scenario's value, then the episodes'
            first = torch.as_tensor(first, dtype=torch.float64).reshape(
                1, *torch.as_tensor(first).shape
            )
            return (
                first
                if drawn is None
                else torch.cat([first, drawn.double().cpu().reshape(n, *first.shape[1:])])
            )

        self.start = rows(list(sc.path.start), None if ep is None else ep["start"])
        self.end = rows(list(sc.path.end), None if ep is None else ep["end"])
        pose = pose_from_config(sc.initial_pose)
        self.pose = tuple(
            rows(p, None if ep is None else q)
            for p, q in zip(pose, ep["pose"] if ep else (None,) * 3)
        )
        self.speed = rows(float(sc.speed), None if ep is None else ep["speed"])
        self.time_offset = rows(
            float(sc.disturbance.time_offset), None if ep is None else ep["time_offset"]
        )
        zeros = torch.zeros(n, dtype=torch.float64)
        self.velocity = tuple(
            rows(float(v), None if ep is None else zeros) for v in sc.initial_velocity
        )
        self.plant = Plant.of(cfg)
        self.episodes = n

    def __call__(self, actor) -> dict:
        s = simulate_pf(
            self.plant,
            ActorGuidance(actor, self.integral),
            self.start,
            self.end,
            self.pose,
            self.speed,
            self.duration,
            self.velocity,
            time_offset=self.time_offset,
        )
        one = take(s, 0)
        out = {**pf_metrics(one, self.dt), "_series": one}
        if self.episodes:
            rest = {k: (v[:, 1:] if v.ndim > 1 else v) for k, v in s.items()}
            d = pf_episodes_summary(rest, self.dt)
            out.update(
                episodes_converged_fraction=d["converged_fraction"],
                episodes_rmse_after_25s_median=d["rmse_after_25s_median"],
                episodes_command_total_variation_median=d["command_total_variation_median"],
            )
        return out


class FormationLiveEval:
    """The FACN alone (no potential) on ``cfg.eval_formation``; ``frames_every`` > 0 also
    renders the fleet every that many steps into ``"_frames"`` (the stage's GIF)."""

    def __init__(self, cfg, pf_heading):
        self.scenario, self.plant = cfg.eval_formation, (cfg.sim, cfg.vessel, cfg.controller)
        self.pf_heading = pf_heading

    def __call__(self, actor, frames_every: int = 0) -> dict:
        from usv_marl.agents.actor_guidance import FACNSpeed
        from usv_marl.formation import formation_metrics, simulate_formation

        frames = [] if frames_every > 0 else None
        s = simulate_formation(
            self.scenario,
            self.plant,
            FACNSpeed(actor),
            self.pf_heading,
            False,
            frames_every,
            frames,
        )
        m = formation_metrics(s, self.scenario)
        a = np.abs(s["alpha_e"][s["t"] >= 15.0]) * DEG
        out = {
            **m,
            "alpha_error_mean_after_15s_deg": float(a.mean()) if a.size else None,
            "_series": s,
        }
        if frames is not None:
            out["_frames"] = frames
        return out


def validate_actor(cfg, stage, actor, pf_heading=None) -> dict:
    """The deterministic actor on ``budget.validation_episodes`` held-out episodes.

    The episodes are drawn from the stage's training distribution (cfg.env with the stage's
    env) with their own seed, ``budget.validation_seed``, so every call sees the same ones: not
    the training episodes (unless ``seed`` equals that seed) and never an evaluation scenario.

    * ``select: best``: one training episode each (``env.max_steps``); returns the mean episode
      return under the stage's reward, its ``score``, and for path following the RMS of y_e
      after 25 s (logged, not used to choose).
    * ``select: best_converged`` (path following): the episodes run as the live evaluation's
      (at rest on long paths, for the scenario's duration; ``PFLiveEval`` with the validation's
      seed and count); returns how many converge (|y_e| < 0.5 m held from 40 s), their median
      RMSE after 25 s and their median command total variation, and scores by the count, then
      the lower median RMSE.
    * ``select: best_smooth`` (path following): the same episodes and figures. A validation
      *passes* when at least ``budget.validation_min_converged`` of the episodes converge and
      their median RMSE after 25 s is at most ``budget.validation_max_median_rmse``; every
      passing policy scores above every other, and among them the lower median total variation
      of r_d scores higher. The others score as under ``best_converged``.
    """
    if stage.select in ("best_converged", "best_smooth"):
        return _validate_convergence(cfg, actor, smooth=stage.select == "best_smooth")
    cfg = with_stage(cfg, stage)
    g, b = TASK_GROUP[stage.task], cfg.budget
    E = int(b.validation_episodes)
    env = make_train_env(
        cfg, stage.task, stage.reward, int(b.validation_seed), pf_heading, num_envs=E
    )
    ret = torch.zeros(E, device=env.device)
    alive = torch.ones(E, dtype=torch.bool, device=env.device)
    sq, n = torch.zeros(E, device=env.device), torch.zeros(E, device=env.device)
    t_late = int(round(25.0 / cfg.sim.dt))
    with torch.no_grad():
        # finished episodes restart: masked out by alive
        for k, td in enumerate(rollout_steps(env, actor, g, int(cfg.env.max_steps))):
            ret += alive * td["next", g, "reward"].reshape(E, -1).mean(-1)
            if stage.task == "path_following" and k + 1 >= t_late:
                y_e = td["next", g, "info", "y_e"][:, 0]
                sq += alive * y_e**2
                n += alive
            alive &= ~td["next", "done"].reshape(E)
            if not alive.any():
                break
    out = {"return": float(ret.mean())}
    if stage.task == "path_following":
        out["cross_track_rms_after_25s"] = float((sq.sum() / n.sum().clamp(min=1)).sqrt())
    out["score"] = [out["return"]]
    return out


def _validate_convergence(cfg, actor, smooth: bool) -> dict:
    b = cfg.budget
    held_out = OmegaConf.merge(
        cfg,
        {"live_eval": {"episodes": int(b.validation_episodes), "seed": int(b.validation_seed)}},
    )
    d = PFLiveEval(held_out)(actor)  # row 0 (the scenario) plays no part in the score
    E = int(b.validation_episodes)
    n = int(round(d["episodes_converged_fraction"] * E))
    median = float(d["episodes_rmse_after_25s_median"])
    tv = float(d["episodes_command_total_variation_median"])
    score = convergence_score(n, median, tv, E, b if smooth else None)
    return {
        "converged": n,
        "rmse_after_25s_median": median,
        "command_total_variation_median": tv,
        "score": score,
    }


def convergence_score(n: int, median: float, tv: float, episodes: int, bar=None) -> list:
    """The score of one validation (higher is better; ``LoopState.best_validation``): the count
    ``n`` of the ``episodes`` that converge, then the lower median RMSE after 25 s ``median``
    (``best_converged``). With ``bar`` (the budget, ``best_smooth``) a validation that meets its
    bar (``validation_min_converged`` of the episodes, ``validation_max_median_rmse``) scores
    above every other, and among those the lower median total variation ``tv`` scores higher."""
    score = [n, -median]
    if bar is None:
        return score
    passes = (
        n >= bar.validation_min_converged * episodes and median <= bar.validation_max_median_rmse
    )
    return [1, -tv] if passes else [0, *score]

"""One DDPG training stage on the batched ``UsvFleetEnv``, read top to bottom.

``train_stage`` collects experience from ``budget.num_envs`` parallel episodes, stores
per-agent transitions in a TorchRL replay buffer, runs ``budget.updates_per_step``
DDPG updates per batched env step, evaluates the deterministic actor on the paper
scenario, logs to TensorBoard and writes checkpoints. ``usv_marl.train`` chains stages
into a curriculum.

Every ``budget.checkpoint_every_frames``, and when SIGINT/SIGTERM/SIGUSR2 arrives,
``stage_last.pt`` gets everything the loop depends on (``_resume_payload``); a stage that
finds it continues from it bit for bit (docs/reliability.md).

A stage with ``select: best`` scores its deterministic actor every
``budget.validation_every_frames`` on held-out episodes of the training distribution
(``validate_actor``) and hands on the best-scoring policy instead of the last one.
"""

from __future__ import annotations

import copy
import json
import signal
import sys
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from tqdm import tqdm

from usv_marl.agents.checkpoint import CheckpointError, actor_payload, atomic_save, safe_load
from usv_marl.agents.actor_critic import ActorCriticAgent
from usv_marl.agents.guidance import ActorGuidance
from usv_marl.cli import check_finite_metrics
from usv_marl.core import make_core
from usv_marl.evaluation import pf_metrics, pose_from_config, simulate_pf, take
from usv_marl.rewards import PFRewardParams, pf_reward

GROUP = {"path_following": "leader", "formation": "follower"}


@dataclass
class StageResult:
    name: str
    directory: Path
    checkpoint: Path
    actor_checkpoint: Path
    metrics: dict
    skipped: bool = False


@dataclass
class LoopState:
    """The training loop's own counters and episode bookkeeping (saved for resuming)."""

    frames: int = 0
    updates: int = 0
    next_eval: int = 0
    next_ckpt: int = 0
    ep_ret: torch.Tensor | None = None
    ep_parts: torch.Tensor | None = None
    a_prev: torch.Tensor | None = None
    history: list = field(default_factory=list)
    last_eval: dict | None = None
    wall_s: float = 0.0
    # select: best: the next validation, every validation so far, and the agent state of the best
    next_val: int = 0
    validations: list = field(default_factory=list)
    best_state: dict | None = None

    def best_validation(self) -> dict | None:
        """The first validation with the highest return (ties keep the earlier policy)."""
        return max(self.validations, key=lambda v: v["return"], default=None)


class Interrupted(RuntimeError):
    """Training stopped on a signal after writing its resume checkpoint."""

    def __init__(self, signum: int, checkpoint: Path, frames: int):
        self.signum, self.checkpoint, self.frames = signum, checkpoint, frames
        self.previous_handler = None
        name = signal.Signals(signum).name
        super().__init__(f"{name} at {frames} frames: wrote {checkpoint}; run the same command again to continue")


class StopSignals:
    """SIGINT, SIGTERM and SIGUSR2 (SLURM's warning before a time limit or pre-emption,
    which submitit forwards) only set a flag: the loop finishes its step, writes the resume
    checkpoint and raises ``Interrupted``. A second SIGINT stops at once. The previous
    handlers come back on exit; ``Interrupted.previous_handler`` is the one for the signal
    received (submitit's requeue handler under ``hydra/launcher=submitit_slurm``)."""

    NAMES = ("SIGINT", "SIGTERM", "SIGUSR2")

    def __enter__(self):
        self.received, self.previous = None, {}
        if threading.current_thread() is threading.main_thread():
            for name in self.NAMES:
                sig = getattr(signal, name, None)
                if sig is not None:
                    self.previous[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame) -> None:
        if self.received == signal.SIGINT and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.received = signum

    def __exit__(self, exc_type, exc, tb) -> None:
        for sig, h in self.previous.items():
            signal.signal(sig, h)
        if isinstance(exc, Interrupted):
            exc.previous_handler = self.previous.get(exc.signum)


def _pf_integral(cfg) -> bool:
    """Whether the path-following stages' X_PF carries y_int (env.pf_integral)."""
    return bool(cfg.env.get("pf_integral", False))


def make_train_env(cfg, stage, seed: int, pf_heading=None, num_envs: int | None = None):
    """The batched env of a stage, with the training distribution of cfg.env."""
    from usv_marl.envs import UsvFleetEnv

    e = cfg.env
    common = dict(
        num_envs=int(num_envs or cfg.budget.num_envs), device=cfg.device, seed=seed, max_steps=e.max_steps,
        path_start=(0.0, 0.0), path_end=(float(e.path_length), 0.0),
        lambda_x=stage.reward.lambda_x, lambda_y=stage.reward.lambda_y, c=stage.reward.c,
        sim=OmegaConf.to_object(cfg.sim), vessel=OmegaConf.to_object(cfg.vessel),
        controller=OmegaConf.to_object(cfg.controller),
        disturbance=bool(e.disturbance), uncertainty=bool(e.uncertainty),
        random_time_offset=tuple(e.random_time_offset),
    )  # fmt: skip
    if stage.task == "path_following":
        return UsvFleetEnv(
            task="path_following", num_followers=0, initial_y_e=0.0,
            random_speed=tuple(e.random_speed), random_y_e=tuple(e.random_y_e),
            random_psi_deg=tuple(e.random_psi_deg), random_path_angle_deg=tuple(e.random_path_angle_deg),
            random_path_length=None if e.random_path_length is None else tuple(e.random_path_length),
            pf_integral=_pf_integral(cfg),
            **common,
        )  # fmt: skip
    if stage.task == "formation":
        return UsvFleetEnv(
            task="formation", num_followers=len(e.formation_followers),
            followers=[dict(f) for f in e.formation_followers],
            random_start_along=tuple(e.random_start_along), speed=float(e.formation_speed),
            heading_policy=pf_heading, potential_field=False, corridor=1e9,
            **common,
        )  # fmt: skip
    raise ValueError(f"unknown task {stage.task!r}")


def evaluate_formation_actor(cfg, actor, pf_heading) -> dict:
    """FACN alone (no potential) on the evaluation formation scenario."""
    from usv_marl.agents.guidance import FACNSpeed
    from usv_marl.formation import formation_metrics, simulate_formation

    ecfg = OmegaConf.create({"scenario": OmegaConf.to_container(cfg.eval_formation), "sim": cfg.sim,
                             "vessel": cfg.vessel, "controller": cfg.controller})  # fmt: skip
    s = simulate_formation(ecfg, FACNSpeed(actor), pf_heading, potential=False)
    m = formation_metrics(s, ecfg)
    a = abs(s["alpha_e"][s["t"] >= 15.0]) * 57.29577951308232
    return {**m, "alpha_error_mean_after_15s_deg": float(a.mean())}


def evaluate_pf_actor(cfg, actor) -> dict:
    """Deterministic run of the actor on the evaluation scenario (cfg.scenario)."""
    sc = cfg.scenario
    core = make_core(cfg.vessel, cfg.controller, cfg.sim, (1,), sc.disturbance, sc.uncertainty)
    s = simulate_pf(
        core, ActorGuidance(actor, _pf_integral(cfg)), torch.tensor(list(sc.path.start)), torch.tensor(list(sc.path.end)),
        pose_from_config(sc.initial_pose), sc.speed, sc.duration, tuple(sc.initial_velocity),
        time_offset=float(sc.disturbance.time_offset),
    )  # fmt: skip
    one = take(s, 0)
    return {**pf_metrics(one, cfg.sim.dt), "_series": one}


def _zero_other_groups(env, td: TensorDict, g: str) -> None:
    """Zero actions for the groups a stage does not learn (the scripted formation leader)."""
    for other in env.groups:
        if other != g:
            td[other, "action"] = env.full_action_spec[other, "action"].zero()


def validate_actor(cfg, stage, actor, pf_heading=None) -> dict:
    """The deterministic actor on ``budget.validation_episodes`` held-out episodes.

    The episodes are drawn from the training distribution (cfg.env) with their own seed,
    ``budget.validation_seed``, so every call sees the same ones: not the training episodes
    (unless ``seed`` equals that seed) and never an evaluation scenario. Returns the mean
    episode return under the stage's reward (what ``select: best`` maximises) and, for path
    following, the RMS of y_e after 25 s over those episodes (logged, not used to choose).
    """
    g, b = GROUP[stage.task], cfg.budget
    E = int(b.validation_episodes)
    env = make_train_env(cfg, stage, int(b.validation_seed), pf_heading, num_envs=E)
    td = env.reset()
    ret = torch.zeros(E, device=env.device)
    alive = torch.ones(E, dtype=torch.bool, device=env.device)
    sq, n = torch.zeros(E, device=env.device), torch.zeros(E, device=env.device)
    t_late = int(round(25.0 / cfg.sim.dt))
    with torch.no_grad():
        for k in range(int(cfg.env.max_steps)):
            td[g] = actor(td[g].exclude("action"))
            _zero_other_groups(env, td, g)
            td, td_next = env.step_and_maybe_reset(td)  # finished episodes restart: masked out by alive
            ret += alive * td["next", g, "reward"].reshape(E, -1).mean(-1)
            if stage.task == "path_following" and k + 1 >= t_late:
                y_e = td["next", g, "observation"][:, 0, 2]
                sq += alive * y_e**2
                n += alive
            alive &= ~td["next", "done"].reshape(E)
            if not alive.any():
                break
            td = td_next
    out = {"return": float(ret.mean())}
    if stage.task == "path_following":
        out["cross_track_rms_after_25s"] = float((sq.sum() / n.sum().clamp(min=1)).sqrt())
    return out


def draw_pf_episodes(cfg, n: int, seed: int, path_length: float | None = None) -> dict:
    """``n`` path-following episodes of the training distribution (``cfg.env``), drawn by the
    training env's own reset with their own ``seed``: path ``start`` and ``end`` (n, 2), initial
    ``pose`` (x, y, psi) and ``speed`` u_d (n,), and ``time_offset``, the phase of omega(t) (n,);
    every vessel starts at rest. ``path_length`` (m) fixes the length instead of drawing it (a
    60 s run at 1.5 m/s passes the end of the shortest training path, 50 m)."""
    if int(n) < 1:
        raise ValueError(f"draw_pf_episodes: n must be >= 1 episode, got {n}")
    if path_length is not None:
        cfg = OmegaConf.merge(cfg, {"env": {"random_path_length": None, "path_length": float(path_length)}})
    stage = OmegaConf.create({"task": "path_following", "reward": {"lambda_x": 1.0, "lambda_y": 1.0, "c": 0.0}})
    env = make_train_env(cfg, stage, seed, num_envs=n)
    env.reset()
    sc, st = env.task.scen, env.task.core.state
    return {"start": sc.start[:, 0], "end": sc.end[:, 0], "pose": (st.x[:, 0], st.y[:, 0], st.psi[:, 0]),
            "speed": sc.speed, "time_offset": env.task.core.time_offset[:, 0]}  # fmt: skip


def _transitions(td: TensorDict, g: str) -> TensorDict:
    """Per-agent transitions of group g, flattened over (envs, agents)."""
    nxt = td["next", g]
    tr = TensorDict(
        {
            "observation": td[g, "observation"],
            "action": td[g, "action"],
            "next": TensorDict(
                {k: nxt[k] for k in ("observation", "reward", "done", "terminated")}, batch_size=nxt.batch_size
            ),
        },
        batch_size=td[g].batch_size,
    )
    return tr.reshape(-1)


class NStep:
    """n-step transitions from a stream of one-step ones (n = 1: the letter's DDPG).

    The stored reward is sum_k gamma^k r_k up to the first episode end in the window, the
    next observation the one n steps later (or at that end), and the loss bootstraps with
    gamma^n. Windows that end in a truncation (the 600-step limit) are dropped: their
    bootstrap would need gamma^k with k < n; that is n - 1 transitions per episode.
    """

    def __init__(self, n: int, gamma: float):
        self.n, self.gamma, self.window = n, gamma, []

    def push(self, tr: TensorDict) -> TensorDict | None:
        if self.n == 1:
            return tr
        self.window.append(tr)
        if len(self.window) < self.n:
            return None
        w, self.window = self.window, self.window[1:]
        r = torch.stack([x["next", "reward"] for x in w])  # (n, B, 1)
        done = torch.stack([x["next", "done"] for x in w])
        term = torch.stack([x["next", "terminated"] for x in w])
        alive = torch.cumprod(torch.cat([torch.ones_like(done[:1]), ~done[:-1]]).float(), 0)
        disc = self.gamma ** torch.arange(self.n, dtype=r.dtype).reshape(-1, 1, 1)
        ret = (disc * alive * r).sum(0)
        ended = done.any(0)
        first = torch.argmax(done.int(), 0)  # index of the first end (0 if none)
        pick = torch.where(ended, first, torch.full_like(first, self.n - 1))
        nobs = torch.stack([x["next", "observation"] for x in w])
        idx = pick.unsqueeze(0).expand(1, *nobs.shape[1:-1], 1).expand(1, *nobs.shape[1:])
        next_obs = nobs.gather(0, idx)[0]
        terminated = torch.gather(term, 0, pick.unsqueeze(0))[0] & ended
        out = w[0].clone()
        out["next", "reward"] = ret
        out["next", "observation"] = next_obs
        out["next", "terminated"] = terminated
        out["next", "done"] = ended
        keep = (~ended | terminated).reshape(-1)
        return out[keep]


def train_stage(cfg, stage, stage_dir: Path, init: Path | None, logger=None, pf_checkpoint: Path | None = None) -> StageResult:
    """Train one stage; returns where its checkpoints are and its final evaluation."""
    task, g = stage.task, GROUP[stage.task]
    frames_total = int(stage.frames or (cfg.budget.pf_frames if task == "path_following" else cfg.budget.formation_frames))
    b = cfg.budget
    a = OmegaConf.merge(cfg.algorithm, {"annealing_frames": cfg.algorithm.annealing_frames or frames_total,
                                    "tau": b.tau if b.tau is not None else cfg.algorithm.tau})  # fmt: skip
    # the first update waits for init_random_frames of experience, in a transferred stage too
    random_frames = learn_after = b.init_random_frames
    fu = b.get("formation_updates_per_step")
    updates_per_step = int(fu) if task == "formation" and fu is not None else int(b.updates_per_step)
    if init is not None:
        # a transferred stage continues where its source ended: no random warm-up, and
        # exploration at the source's final scale (a fresh, large noise would undo the
        # source policy while the critic learns the new reward)
        a.sigma_init = a.sigma_end
        random_frames = 0
        # but learn_after stays: its experience is collected with the transferred policy, and
        # updating from the first 128 transitions overfits the critic to a few steps of a few
        # episodes and can wreck the policy it was given (measured: one of three seeds went
        # from 0.04 m to 13 m RMSE on paper_pf without this wait)
    torch.manual_seed(cfg.seed)
    pf_heading = None
    if task == "formation":  # every vehicle steers with the frozen PFACN
        from usv_marl.agents.guidance import ActorHeading, load_pf_actor, reads_integral

        pf_actor, pf_ck = load_pf_actor(pf_checkpoint, cfg.device)
        for p_ in pf_actor.parameters():
            p_.requires_grad_(False)
        pf_heading = ActorHeading(pf_actor, reads_integral(pf_ck["obs_dim"]))
    env = make_train_env(cfg, stage, cfg.seed, pf_heading)
    spec = env.full_action_spec[g, "action"]
    low, high = spec.space.low.reshape(-1, 1)[0], spec.space.high.reshape(-1, 1)[0]
    obs_dim = env.full_observation_spec[g, "observation"].shape[-1]
    obs_scale = list(a.pf_obs_scale if task == "path_following" else a.formation_obs_scale)
    if task == "path_following" and _pf_integral(cfg):
        obs_scale.append(float(a.pf_int_scale))
    agent = ActorCriticAgent(a, obs_dim, low, high, obs_scale, cfg.device)
    nstep = NStep(int(b.n_step), a.gamma)
    agent.loss.make_value_estimator(gamma=a.gamma ** int(b.n_step))
    if init is not None:  # transfer: every network parameter (actor, critic(s) and their targets)
        ck = safe_load(init)
        src = ck.get("algorithm", "ddpg")  # stage checkpoints before the algorithm group were DDPG's
        if src != a.name:
            raise CheckpointError(f"{init} is a {src} stage and this stage runs {a.name}: its critic does not transfer "
                                  f"to {a.name}'s ({src} and {a.name} have different critics); train the source stage "
                                  f"with algorithm={a.name}")  # fmt: skip
        agent.loss.load_state_dict(ck["agent"]["loss"])
    rb = TensorDictReplayBuffer(
        storage=LazyTensorStorage(min(a.buffer_size, frames_total), device=cfg.device), batch_size=a.batch_size
    )
    rp = PFRewardParams(stage.reward.lambda_x, stage.reward.lambda_y, stage.reward.c)

    td = env.reset()
    E = cfg.budget.num_envs
    loop = LoopState(next_eval=b.eval_every_frames, next_ckpt=b.checkpoint_every_frames, ep_ret=torch.zeros(E),
                     ep_parts=torch.zeros(E, 4), a_prev=torch.zeros(E), next_val=b.validation_every_frames)  # fmt: skip
    select_best = stage.select == "best"
    resume_ck = stage_dir / "stage_last.pt"
    if getattr(cfg, "resume", True) and resume_ck.is_file():
        td = _restore(resume_ck, agent, env, rb, nstep, loop)
        print(f"[{stage.name}] resumed from {resume_ck} at {loop.frames} frames (resume=false starts over)", file=sys.stderr)
    frames, updates, next_eval, next_ckpt = loop.frames, loop.updates, loop.next_eval, loop.next_ckpt
    ep_ret, ep_parts, a_prev, history, last_eval = loop.ep_ret, loop.ep_parts, loop.a_prev, loop.history, loop.last_eval
    t0 = time.perf_counter() - loop.wall_s
    tty = sys.stderr.isatty()
    bar = tqdm(total=frames_total, initial=frames, desc=stage.name, unit="fr", disable=not cfg.progress,
               dynamic_ncols=True, mininterval=0.5 if tty else 15.0)  # fmt: skip
    with StopSignals() as stop:
        while frames < frames_total:
            # 1. act: uniform random first, then the actor plus annealed exploration noise
            with torch.no_grad():
                if frames < random_frames:
                    td[g, "action"] = spec.rand()
                else:
                    td[g] = agent.explore(td[g].exclude("action"))
                _zero_other_groups(env, td, g)
            # 2. step every env; finished episodes are reset in td_next
            td, td_next = env.step_and_maybe_reset(td)
            tr = nstep.push(_transitions(td, g))
            if tr is not None and tr.numel():
                rb.extend(tr)
            n_new = td[g].batch_size.numel()
            frames += n_new
            agent.noise.step(n_new)
            bar.update(n_new)
            # episode bookkeeping: returns and, for PF, the reward's parts
            if task == "path_following":
                obs1 = td["next", g, "observation"][:, 0]
                act = td[g, "action"][:, 0, 0]
                terms = pf_reward(obs1[:, 4], obs1[:, 2], obs1[:, 0], (act - a_prev) / cfg.sim.dt, rp)
                ep_parts += torch.stack([terms.r_xe, terms.r_ye, terms.r_psi_e, -terms.rate_penalty], -1)
                a_prev = act
            ep_ret += td["next", g, "reward"].reshape(E, -1).mean(-1)
            done = td["next", "done"].reshape(E)
            if done.any():
                for i in done.nonzero().flatten().tolist():
                    history.append(float(ep_ret[i]))
                    if logger is not None:
                        logger.log_scalar(f"{stage.name}/episode_reward", float(ep_ret[i]), step=frames)
                        if task == "path_following":
                            for k, name in enumerate(("r_xe", "r_ye", "r_psi_e", "action_rate_penalty")):
                                logger.log_scalar(f"{stage.name}/episode_{name}", float(ep_parts[i, k]), step=frames)
                ep_ret[done] = 0.0
                ep_parts[done] = 0.0
                a_prev[done] = 0.0
            # 3. learn
            if frames >= learn_after and len(rb) >= a.batch_size:
                for _ in range(updates_per_step):
                    losses = agent.update(rb.sample())
                    updates += 1
                if logger is not None and updates % 200 < updates_per_step:
                    logger.log_scalar(f"{stage.name}/loss_actor", float(losses["loss_actor"].detach()), step=frames)
                    logger.log_scalar(f"{stage.name}/loss_critic", float(losses["loss_critic"].detach()), step=frames)
                    logger.log_scalar(f"{stage.name}/q_value", float(losses["q_value"].detach().mean()), step=frames)
                    logger.log_scalar(f"{stage.name}/exploration_sigma", agent.exploration_scale(), step=frames)
            td = td_next
            # 4. evaluate and checkpoint
            if frames >= next_eval or frames >= frames_total:
                next_eval += b.eval_every_frames
                if task == "formation":
                    last_eval = evaluate_formation_actor(cfg, agent.actor, pf_heading)
                    bar.set_postfix(alpha=f"{last_eval['alpha_error_mean_after_15s_deg']:.2f}", ret=_mean(history[-20:]))
                    if logger is not None:
                        logger.log_scalar(f"{stage.name}/eval_alpha_error_mean_after_15s_deg",
                                          last_eval["alpha_error_mean_after_15s_deg"], step=frames)  # fmt: skip
                if task == "path_following":
                    last_eval = evaluate_pf_actor(cfg, agent.actor)
                    bar.set_postfix(rmse25=last_eval["cross_track_rmse_after_25s"], ret=_mean(history[-20:]))
                    if logger is not None:
                        for k in ("cross_track_rmse_after_25s", "command_total_variation", "mean_reward_target"):
                            if last_eval[k] is not None:  # None: the scenario is shorter than the metric's window
                                logger.log_scalar(f"{stage.name}/eval_{k}", float(last_eval[k]), step=frames)
                        _log_trajectory(logger, stage.name, last_eval["_series"], cfg, frames)
            # 4b. select: best: score the actor on the held-out validation episodes, keep the best
            if select_best and (frames >= loop.next_val or frames >= frames_total):
                loop.next_val += b.validation_every_frames
                v = {**validate_actor(cfg, stage, agent.actor, pf_heading), "frames": frames}
                loop.validations.append(v)
                if loop.best_validation() is v:
                    loop.best_state = copy.deepcopy(agent.state_dict())
                if logger is not None:
                    for k, x in v.items():
                        if k != "frames":
                            logger.log_scalar(f"{stage.name}/validation_{k}", x, step=frames)
            # 5. periodic checkpoint, and the one a signal asks for: everything to continue exactly
            interrupted = stop.received is not None
            if (frames >= next_ckpt or interrupted) and frames < frames_total:
                if frames >= next_ckpt:
                    next_ckpt += b.checkpoint_every_frames
                state = replace(loop, frames=frames, updates=updates, next_eval=next_eval, next_ckpt=next_ckpt,
                                ep_ret=ep_ret, ep_parts=ep_parts, a_prev=a_prev, history=history,
                                last_eval=_public(last_eval), wall_s=time.perf_counter() - t0)  # fmt: skip
                _save_stage(stage_dir, agent, task, obs_dim, obs_scale, cfg, stage, frames, updates, final=False,
                            resume=_resume_payload(state, td, env, rb, nstep))  # fmt: skip
                if interrupted:
                    raise Interrupted(stop.received, resume_ck, frames)
    bar.close()
    wall = time.perf_counter() - t0
    selection = {}
    if select_best:
        # hand on the best-validated policy (all of the agent: the next stage transfers its networks)
        best = loop.best_validation()
        selection = {"selected_frames": best["frames"], "validation_selected": best, "validations": loop.validations}
        if best["frames"] != frames:
            agent.load_state_dict(loop.best_state)
            last_eval = (evaluate_formation_actor(cfg, agent.actor, pf_heading) if task == "formation"
                         else evaluate_pf_actor(cfg, agent.actor))  # fmt: skip
        print(f"[{stage.name}] selected the policy of {best['frames']} frames "
              f"(validation return {best['return']:.2f})", file=sys.stderr)  # fmt: skip
    metrics = {k: v for k, v in (last_eval or {}).items() if not k.startswith("_")}
    metrics.update(selection)
    if task == "formation":
        metrics["pf_checkpoint"] = str(pf_checkpoint)
    metrics.update(frames=frames, updates=updates, wall_s=wall, mean_return_last_20=_mean(history[-20:]))
    check_finite_metrics(metrics)
    ck, actor_ck = _save_stage(stage_dir, agent, task, obs_dim, obs_scale, cfg, stage, frames, updates, final=True,
                               metrics=metrics, actor_frames=selection.get("selected_frames"))  # fmt: skip
    (stage_dir / "metrics.json").write_text(json.dumps(metrics, indent=2))
    resume_ck.unlink(missing_ok=True)  # the stage is complete: stage.pt holds its result
    return StageResult(stage.name, stage_dir, ck, actor_ck, metrics)


def _public(ev: dict | None) -> dict | None:
    return None if ev is None else {k: v for k, v in ev.items() if not k.startswith("_")}


def _resume_payload(st: LoopState, td: TensorDict, env, rb, nstep: NStep) -> dict:
    """What a resumed run needs beyond the agent: env state and RNG, the pending batched
    tensordict, the n-step window, the whole replay buffer, the torch RNG and the loop's
    counters. The same seed then continues bit for bit (tests/test_resume.py)."""
    return {
        "loop": {"frames": st.frames, "updates": st.updates, "next_eval": st.next_eval, "next_ckpt": st.next_ckpt,
                 "ep_ret": st.ep_ret, "ep_parts": st.ep_parts, "a_prev": st.a_prev,
                 "history": torch.tensor(st.history, dtype=torch.float64), "last_eval": json.dumps(st.last_eval),
                 "wall_s": st.wall_s, "next_val": st.next_val,
                 "validations": json.dumps(st.validations)},
        "best_state": st.best_state,
        "td": td.state_dict(),
        "nstep_window": [w.state_dict() for w in nstep.window],
        "replay_buffer": rb.state_dict(),
        "env": env.task.state_dict(),
        "rng_torch": torch.get_rng_state(),
    }  # fmt: skip


def _restore(path: Path, agent, env, rb, nstep: NStep, st: LoopState) -> TensorDict:
    """Load a resume checkpoint written by ``_save_stage(..., resume=...)`` into fresh objects."""
    from usv_marl.agents.checkpoint import CheckpointError

    ck = safe_load(path)
    r = ck.get("resume")
    if r is None:
        raise CheckpointError(f"checkpoint {path} has no resume state (written by an older version); delete it or pass resume=false")
    try:
        agent.load_state_dict(ck["agent"])
        rb.load_state_dict(r["replay_buffer"])
        env.task.load_state_dict(r["env"])
    except (KeyError, RuntimeError, ValueError) as e:
        raise CheckpointError(f"checkpoint {path} does not match this stage's config ({str(e).splitlines()[0][:160]})") from None

    def td_of(sd):
        t = TensorDict()
        t.load_state_dict(sd, strict=False)
        return t.to(env.device)

    nstep.window = [td_of(w) for w in r["nstep_window"]]
    lp = r["loop"]
    st.frames, st.updates, st.next_eval, st.next_ckpt = (int(lp[k]) for k in ("frames", "updates", "next_eval", "next_ckpt"))
    st.ep_ret, st.ep_parts, st.a_prev = lp["ep_ret"], lp["ep_parts"], lp["a_prev"]
    st.history, st.last_eval, st.wall_s = lp["history"].tolist(), json.loads(lp["last_eval"]), float(lp["wall_s"])
    st.next_val, st.validations = int(lp.get("next_val", st.next_val)), json.loads(lp.get("validations", "[]"))
    st.best_state = r.get("best_state")
    torch.set_rng_state(r["rng_torch"])
    return td_of(r["td"])


def _mean(x) -> float | None:
    return float(sum(x) / len(x)) if x else None  # None: no episode has ended yet


def _save_stage(d: Path, agent, task, obs_dim, obs_scale, cfg, stage, frames, updates, final: bool, metrics=None,
                resume=None, actor_frames=None):
    """stage.pt (or stage_last.pt) and, when final, actor.pt; ``actor_frames``: the frames of the
    policy handed on when it is not the last (select: best), recorded in the actor checkpoint."""
    actor = actor_payload(agent, task, obs_dim, obs_scale, {"stage": stage.name, "frames": actor_frames or frames})
    payload = {
        "format": 1,
        "kind": "stage",
        "task": task,
        "algorithm": agent.cfg.name,
        "agent": agent.state_dict(),
        "actor_checkpoint": actor,
        "counters": {"frames": frames, "updates": updates},
        "config": OmegaConf.to_yaml(cfg),
        "stage": OmegaConf.to_yaml(stage),
        "metrics": json.dumps(metrics or {}),
    }
    if resume is not None:
        payload["resume"] = resume
    ck = atomic_save(payload, d / ("stage.pt" if final else "stage_last.pt"))
    actor_ck = atomic_save(actor, d / "actor.pt") if final else None
    return ck, actor_ck


def _log_trajectory(logger, name, s, cfg, step) -> None:
    from usv_marl.plotting import plot_pf_run

    try:
        import matplotlib.pyplot as plt
        from PIL import Image

        path = Path(logger.log_dir) / f"_traj_{name}.png"
        plot_pf_run(s, list(cfg.scenario.path.start), list(cfg.scenario.path.end), path, f"{name} @ {step} frames")
        img = torch.from_numpy(__import__("numpy").array(Image.open(path).convert("RGB"))).permute(2, 0, 1)
        logger.experiment.add_image(f"{name}/eval_trajectory", img, global_step=step)
        plt.close("all")
    except Exception:  # figures are a convenience; never let them stop training
        pass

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

from usv_marl.agents.actor_critic import NEXT_STEP_OBSERVATION, PREVIOUS_ACTION, ActorCriticAgent
from usv_marl.agents.checkpoint import CheckpointError, actor_payload, atomic_save, safe_load
from usv_marl.cli import check_finite_metrics
from usv_marl.config import TASK_GROUP
from usv_marl.dashboard import Stopwatch
from usv_marl.episodes import make_train_env, pf_integral, with_stage, zero_other_groups
from usv_marl.live_eval import FormationLiveEval, PFLiveEval, validate_actor
from usv_marl.rewards import PF_REWARD_PARTS, PFRewardParams, pf_reward_from_basis

# ("next", REWARD_BASIS) of a path-following transition: the n-step discounted sum of its
# reward's unit-weight parts (rewards.PF_REWARD_BASIS), from which any r_PF follows
REWARD_BASIS = "reward_basis"
# a path-following stage's replay buffer, written beside stage.pt for algorithm.transfer_replay
REPLAY_FILE = "replay.pt"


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
    history: list = field(default_factory=list)
    last_eval: dict | None = None
    wall_s: float = 0.0
    # select: best: the next validation, every validation so far, and the agent state of the best
    next_val: int = 0
    validations: list = field(default_factory=list)
    best_state: dict | None = None

    def best_validation(self) -> dict | None:
        """The first validation with the highest score (ties keep the earlier policy): the
        return (select: best), or the held-out episodes that converge, then the lower median
        RMSE (select: best_converged)."""
        return max(
            self.validations,
            key=lambda v: tuple(v["score"] if "score" in v else [v["return"]]),
            default=None,
        )


class Interrupted(RuntimeError):
    """Training stopped on a signal after writing its resume checkpoint."""

    def __init__(self, signum: int, checkpoint: Path, frames: int):
        self.signum, self.checkpoint, self.frames = signum, checkpoint, frames
        self.previous_handler = None
        name = signal.Signals(signum).name
        super().__init__(
            f"{name} at {frames} frames: wrote {checkpoint}; run the same command again to continue"
        )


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


def group_transitions(td: TensorDict, g: str, inputs=(), basis=()) -> TensorDict:
    """Per-agent transitions of group g, flattened over (envs, agents); ``inputs``: further
    keys of the group (e.g. an asymmetric critic's ``PREVIOUS_ACTION``), kept now and next;
    ``basis``: the info keys of the reward's unit-weight parts, kept as ("next", REWARD_BASIS)."""
    nxt = td["next", g]
    now = {"observation": td[g, "observation"], "action": td[g, "action"]}
    later = {k: nxt[k] for k in ("observation", "reward", "done", "terminated")}
    for k in inputs:
        now[k], later[k] = td[g][k], nxt[k]
    if basis:
        later[REWARD_BASIS] = torch.stack([nxt["info", k] for k in basis], dim=-1)
    tr = TensorDict(
        {**now, "next": TensorDict(later, batch_size=nxt.batch_size)},
        batch_size=td[g].batch_size,
    )
    return tr.reshape(-1)


class NStep:
    """n-step transitions from a stream of one-step ones (n = 1: the letter's DDPG).

    The stored reward is sum_k gamma^k r_k up to the first episode end in the window (and so
    is ("next", REWARD_BASIS) where the transitions carry it), the next observation the one n
    steps later (or at that end), and the loss bootstraps with gamma^n. Windows that end in a
    truncation (the 600-step limit) are dropped: their bootstrap would need gamma^k with k < n;
    that is n - 1 transitions per episode.
    """

    def __init__(self, n: int, gamma: float, inputs=(), keep_next_step: bool = False):
        self.n, self.gamma, self.window = n, gamma, []
        self.inputs = ("observation", *inputs)  # what "next" holds of the step n later
        # also keep the observation one step later as NEXT_STEP_OBSERVATION (for any n)
        self.keep_next_step = keep_next_step

    def push(self, tr: TensorDict) -> TensorDict | None:
        if self.keep_next_step:
            tr[NEXT_STEP_OBSERVATION] = tr["next", "observation"]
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
        terminated = torch.gather(term, 0, pick.unsqueeze(0))[0] & ended
        out = w[0].clone()
        for k in self.inputs:
            later = torch.stack([x["next", k] for x in w])  # (n, B, ...)
            p = pick.reshape(1, -1, *[1] * (later.dim() - 2))
            out["next", k] = later.gather(0, p.expand(1, *later.shape[1:]))[0]
        out["next", "reward"] = ret
        if REWARD_BASIS in w[0]["next"].keys():
            b = torch.stack([x["next", REWARD_BASIS] for x in w])  # (n, B, 4)
            out["next", REWARD_BASIS] = (disc * alive * b).sum(0)
        out["next", "terminated"] = terminated
        out["next", "done"] = ended
        keep = (~ended | terminated).reshape(-1)
        return out[keep]


LOG_EVERY_STEPS = 50  # batched env steps between two points of the loss and throughput curves


@dataclass
class StageSetup:
    """What ``train_stage`` builds before its loop: the env, the agent and its replay buffer."""

    env: object
    agent: ActorCriticAgent
    rb: TensorDictReplayBuffer
    nstep: NStep
    algo: object  # the stage's algorithm config (cfg.algorithm with stage.algorithm's changes)
    frames_total: int
    random_frames: int
    learn_after: int
    updates_per_step: int
    obs_dim: int
    obs_scale: list
    pf_heading: object = None
    prior: object = None  # the jump-start law (agents/prior.py), None: off
    critic_inputs: tuple = ()  # the critic's inputs beyond observation and action
    # the first updates train the critic alone: after the prior's cloning, or in a transferred
    # stage (algorithm.transfer_critic_updates)
    critic_only_updates: int = 0
    # the info keys of the reward's unit-weight parts that transitions keep (path following)
    basis: tuple = ()
    carried: int = 0  # transitions carried over from the source stage (algorithm.transfer_replay)


def setup_stage(cfg, stage, init: Path | None, pf_checkpoint: Path | None) -> StageSetup:
    cfg = with_stage(cfg, stage)  # the stage's own env and algorithm changes
    task, b = stage.task, cfg.budget
    frames_total = int(
        stage.frames or (b.pf_frames if task == "path_following" else b.formation_frames)
    )
    algo = OmegaConf.merge(
        cfg.algorithm,
        {
            "annealing_frames": cfg.algorithm.annealing_frames or frames_total,
        },
    )
    # the first update waits for init_random_frames of experience, in a transferred stage too
    random_frames = learn_after = b.init_random_frames
    fu = b.get("formation_updates_per_step")
    updates_per_step = (
        int(fu) if task == "formation" and fu is not None else int(b.updates_per_step)
    )
    if init is not None:
        # a transferred stage continues where its source ended: no random warm-up, and
        # exploration at the source's final scale (a fresh, large noise would undo the
        # source policy while the critic learns the new reward); learn_after stays, so the
        # critic does not fit the first few steps of the transferred policy (docs/training.md)
        algo.sigma_init = algo.sigma_end
        random_frames = 0
    torch.manual_seed(cfg.seed)
    pf_heading = None
    if task == "formation":  # every vehicle steers with the frozen PFACN
        from usv_marl.agents.actor_guidance import load_pf_heading

        pf_heading = load_pf_heading(pf_checkpoint, cfg.device)
    env = make_train_env(cfg, stage.task, stage.reward, cfg.seed, pf_heading)
    g = TASK_GROUP[task]
    spec = env.full_action_spec[g, "action"]
    low, high = spec.space.low.reshape(-1, 1)[0], spec.space.high.reshape(-1, 1)[0]
    obs_dim = env.full_observation_spec[g, "observation"].shape[-1]
    obs_scale = list(algo.pf_obs_scale if task == "path_following" else algo.formation_obs_scale)
    if task == "path_following" and pf_integral(cfg):
        obs_scale.append(float(algo.pf_int_scale))
    # the asymmetric critic reads the previous command (path following only: r_F has no term in it)
    prev = bool(algo.critic_previous_action) and task == "path_following"
    critic_inputs = (PREVIOUS_ACTION,) if prev else ()
    features = algo.pf_features if task == "path_following" else None  # X_F has no course
    mirror_odd = bool(algo.pf_mirror_odd) and task == "path_following"  # X_F has no mirror
    agent = ActorCriticAgent(
        algo,
        obs_dim,
        low,
        high,
        obs_scale,
        cfg.device,
        prev,
        control_period=float(cfg.sim.dt),
        features=features,
        mirror_odd=mirror_odd,
    )
    nstep = NStep(int(b.n_step), algo.gamma, critic_inputs, algo.actor_rate_penalty > 0)
    agent.loss.make_value_estimator(gamma=algo.gamma ** int(b.n_step))
    if init is not None:  # transfer: every network parameter (actor, critic(s) and their targets)
        ck = safe_load(init)
        # stage checkpoints before the algorithm group were DDPG's
        src = ck.get("algorithm", "ddpg")
        if src != algo.name:
            raise CheckpointError(
                f"{init} is a {src} stage and this stage runs {algo.name}: its critic does not "
                f"transfer to {algo.name}'s ({src} and {algo.name} have different critics); train the "
                f"source stage with algorithm={algo.name}"
            )
        had = [tuple(k) for k in ck.get("critic_inputs", [])]
        if had != list(critic_inputs):
            raise CheckpointError(
                f"{init}'s critic reads {had or 'no input'} beyond observation and action, this "
                f"stage's reads {list(critic_inputs) or 'none'}: its critic does not transfer; "
                f"train both stages with the same algorithm.critic_previous_action"
            )
        had = ck["actor_checkpoint"].get("features")
        if had != features:
            raise CheckpointError(
                f"{init}'s networks read the features {had!r}, this stage's {features!r}: they do "
                f"not transfer; train both stages with the same algorithm.pf_features"
            )
        had = bool(ck["actor_checkpoint"].get("mirror_odd", False))
        if had != mirror_odd:
            raise CheckpointError(
                f"{init}'s actor has pf_mirror_odd={had}, this stage's {mirror_odd}: it does not "
                f"transfer; train both stages with the same algorithm.pf_mirror_odd"
            )
        agent.loss.load_state_dict(ck["agent"]["loss"])
        agent.restart_average()  # the average (if any) starts at the transferred actor
        if algo.transfer_actor_anchor > 0:  # the source's actor anchors this stage's
            agent.anchor_to(algo.transfer_actor_anchor)
    basis = env.task.reward_basis_names(g) if task == "path_following" else ()
    carried = None
    if init is not None and algo.transfer_replay and task == "path_following":
        carried = carried_replay(init.parent / REPLAY_FILE, nstep, stage.reward, cfg.device)
    n_carried = 0 if carried is None else carried.shape[0]
    rb = TensorDictReplayBuffer(
        storage=LazyTensorStorage(
            min(algo.buffer_size, frames_total + n_carried), device=cfg.device
        ),
        batch_size=algo.batch_size,
    )
    if carried is not None:
        rb.extend(carried)
    prior = None
    if algo.prior is not None and task == "path_following":
        from usv_marl.agents.prior import ObservationLaw

        gains = {} if algo.prior_k_chi is None else {"k_chi": float(algo.prior_k_chi)}
        if algo.prior_course_lead is not None:
            gains["course_lead"] = float(algo.prior_course_lead)
        law = ObservationLaw.named(algo.prior, env.task.pf_obs_names, **gains)
        if init is None:  # the jump-start: the law acts, then learning starts
            prior = law
            random_frames = learn_after = int(algo.prior_frames)
        if algo.prior_pull > 0:  # the pull, in every path-following stage
            if algo.prior_pull_course_lead is not None:  # toward the law with its own lead
                lead = {**gains, "course_lead": float(algo.prior_pull_course_lead)}
                law = ObservationLaw.named(algo.prior, env.task.pf_obs_names, **lead)
            agent.pull_to(law, algo.prior_pull, algo.prior_pull_width)
    if prior is not None:
        critic_only = int(algo.prior_critic_updates)
    else:
        critic_only = int(algo.transfer_critic_updates) if init is not None else 0
    return StageSetup(
        env,
        agent,
        rb,
        nstep,
        algo,
        frames_total,
        random_frames,
        learn_after,
        updates_per_step,
        obs_dim,
        obs_scale,
        pf_heading,
        prior,
        critic_inputs,
        critic_only,
        basis,
        n_carried,
    )


def save_replay(rb: TensorDictReplayBuffer, nstep: NStep, sigma_y: float, path: Path) -> Path:
    """A path-following stage's replay buffer (its n-step transitions with their
    REWARD_BASIS, whose unit_r_ye has the stage's width ``sigma_y``), for a later stage's
    ``algorithm.transfer_replay``."""
    stored = rb.storage.get(torch.arange(len(rb))).exclude("index")
    return atomic_save(
        {
            "format": 1,
            "n_step": nstep.n,
            "gamma": nstep.gamma,
            "sigma_y": float(sigma_y),
            "transitions": stored.to_dict(),
        },
        path,
    )


def carried_replay(path: Path, nstep: NStep, reward, device) -> TensorDict:
    """The source stage's replay buffer (``save_replay``) with every stored n-step reward
    relabelled with this stage's reward (lambda_x, lambda_y, c) from its REWARD_BASIS, exact up
    to float rounding (rewards.pf_reward_from_basis is linear): ``algorithm.transfer_replay``."""
    if not path.is_file():
        raise CheckpointError(
            f"algorithm.transfer_replay: {path} is missing (its stage was trained before stages "
            f"kept their replay buffer); delete {path.parent} to train it again"
        )
    d = safe_load(path)
    if (int(d["n_step"]), float(d["gamma"])) != (nstep.n, float(nstep.gamma)):
        raise CheckpointError(
            f"algorithm.transfer_replay: {path} holds {d['n_step']}-step returns at gamma "
            f"{d['gamma']}, this stage uses {nstep.n} and {nstep.gamma}"
        )
    # the basis's unit_r_ye has its stage's width: another width is not a weighting of it
    had = float(d.get("sigma_y", 1.0))  # (stages before the key had the letter's 1 m)
    if had != float(reward.sigma_y):
        raise CheckpointError(
            f"algorithm.transfer_replay: {path}'s r_ye has sigma_y = {had} m, this stage's "
            f"reward.sigma_y = {reward.sigma_y} m: its rewards cannot be relabelled exactly"
        )
    n = d["transitions"]["action"].shape[0]
    tr = TensorDict.from_dict(d["transitions"], batch_size=[n], device=device)
    if (NEXT_STEP_OBSERVATION in tr.keys()) != nstep.keep_next_step:
        raise CheckpointError(
            f"algorithm.transfer_replay: {path}'s stage and this one differ in "
            "algorithm.actor_rate_penalty (on in one, off in the other): their transitions differ"
        )
    p = PFRewardParams(
        float(reward.lambda_x), float(reward.lambda_y), float(reward.c), float(reward.sigma_y)
    )
    relabelled = pf_reward_from_basis(tr["next", REWARD_BASIS], p).unsqueeze(-1)
    tr["next", "reward"] = relabelled.to(tr["next", "reward"].dtype)
    return tr


def train_stage(
    cfg, stage, stage_dir: Path, init: Path | None, board=None, pf_checkpoint: Path | None = None
) -> StageResult:
    """Train one stage; returns where its checkpoints are and its final evaluation. ``board``
    (a ``usv_marl.dashboard.StageBoard``) receives its TensorBoard scalars, figures and hparams.
    The loop reads top to bottom; ``StageRun`` holds its state and does each part."""
    run = StageRun.start(cfg, stage, stage_dir, init, board, pf_checkpoint)
    td = run.td
    with StopSignals() as stop:
        while run.loop.frames < run.su.frames_total:
            td, td_next = run.collect(td)  # 1-2. act, step every env, store, episode returns
            run.learn()  # 3. gradient updates
            td = td_next
            run.evaluate()  # 4. the live evaluation (and, with select: best, the validation)
            run.checkpoint(td, stop.received)  # 5. periodic, or the one a signal asks for
    return run.finish()


# the flag of a group's entries at the first step of an episode (TorchRL's InitTracker key)
IS_INIT = "is_init"


@dataclass
class StageRun:
    """Everything one stage's loop works on: the setup (env, agent, buffer), the loop's
    counters (``LoopState``, what a resume restores), the live evaluation and the logging."""

    cfg: object
    stage: object
    stage_dir: Path
    board: object
    pf_checkpoint: Path | None
    su: StageSetup
    loop: LoopState
    live: object
    eval_every: int
    td: TensorDict
    t0: float
    watch: Stopwatch
    bar: tqdm
    steps: int = 0

    @property
    def task(self) -> str:
        return self.stage.task

    @property
    def group(self) -> str:
        return TASK_GROUP[self.stage.task]

    @property
    def resume_checkpoint(self) -> Path:
        return self.stage_dir / "stage_last.pt"

    @classmethod
    def start(cls, cfg, stage, stage_dir: Path, init, board, pf_checkpoint) -> StageRun:
        """Build the stage (``setup_stage``) and its loop state; continue from
        ``stage_last.pt`` when there is one and ``cfg.resume``."""
        b = cfg.budget
        su = setup_stage(cfg, stage, init, pf_checkpoint)
        live = (
            PFLiveEval(cfg)
            if stage.task == "path_following"
            else FormationLiveEval(cfg, su.pf_heading)
        )
        # ceil: the last evaluation is at the end
        eval_every = -(-su.frames_total // int(cfg.live_eval.points))
        td = su.env.reset()
        E, dev = b.num_envs, su.env.device
        loop = LoopState(
            next_eval=eval_every,
            next_ckpt=b.checkpoint_every_frames,
            ep_ret=torch.zeros(E, device=dev),
            ep_parts=torch.zeros(E, len(PF_REWARD_PARTS), device=dev),
            next_val=b.validation_every_frames,
        )
        resume_ck = stage_dir / "stage_last.pt"
        resumed = cfg.resume and resume_ck.is_file()
        if resumed:
            td = restore_checkpoint(resume_ck, su.agent, su.env, su.rb, su.nstep, loop)
            print(
                f"[{stage.name}] resumed from {resume_ck} at {loop.frames} frames "
                "(resume=false starts over)",
                file=sys.stderr,
            )
        # the stage's first step starts every exploration process afresh (a resumed run's td
        # carries the flag it was saved with)
        g = TASK_GROUP[stage.task]
        if IS_INIT not in td[g].keys():
            td[g, IS_INIT] = torch.ones_like(td[g, "done"])
        if board is not None:
            board.start(loop.frames if resumed else None)
        bar = tqdm(
            total=su.frames_total,
            initial=loop.frames,
            desc=stage.name,
            unit="fr",
            disable=not cfg.progress,
            dynamic_ncols=True,
            mininterval=0.5 if sys.stderr.isatty() else 15.0,
        )
        t0 = time.perf_counter() - loop.wall_s
        watch = Stopwatch(loop.frames, loop.updates)
        return cls(
            cfg,
            stage,
            stage_dir,
            board,
            pf_checkpoint,
            su,
            loop,
            live,
            eval_every,
            td,
            t0,
            watch,
            bar,
        )

    def collect(self, td: TensorDict) -> tuple[TensorDict, TensorDict]:
        """Act (uniform random first, then the actor plus annealed exploration noise), step
        every env (finished episodes are reset in the second td), store the transitions."""
        tic = time.perf_counter()
        su, g, loop = self.su, self.group, self.loop
        with torch.no_grad():
            if loop.frames < su.random_frames and su.prior is not None:  # the law plus noise
                obs = td[g].exclude("action")
                td[g] = su.agent.noise(obs.set("action", su.prior(obs["observation"])))
            elif loop.frames < su.random_frames:
                td[g, "action"] = su.env.full_action_spec[g, "action"].rand()
            else:
                td[g] = su.agent.explore(td[g].exclude("action"))
            zero_other_groups(su.env, td, g)
        td, td_next = su.env.step_and_maybe_reset(td)
        # where an episode starts next step, an exploration process with a state (TorchRL's OU
        # noise) starts afresh: the "is_init" flag that TorchRL's InitTracker would write
        td_next[g, IS_INIT] = td["next", g, "done"].clone()
        tr = su.nstep.push(group_transitions(td, g, su.critic_inputs, su.basis))
        if tr is not None and tr.numel():
            su.rb.extend(tr)
        n_new = td[g].batch_size.numel()
        loop.frames += n_new
        self.steps += 1
        su.agent.noise.step(n_new)
        self.bar.update(n_new)
        episode_bookkeeping(loop, td, g, self.task, self.board, loop.frames)
        self.watch.add("env", time.perf_counter() - tic)
        return td, td_next

    def learn(self) -> None:
        """``updates_per_step`` updates once the warm-up has passed and the buffer holds a batch."""
        su, loop, board = self.su, self.loop, self.board
        if loop.frames < su.learn_after or len(su.rb) < su.algo.batch_size:
            return
        tic = time.perf_counter()
        critic_only = su.critic_only_updates  # the actor waits while the critic learns
        if su.algo.actor_lr_decay > 0:  # the actor's rate, decayed linearly over the stage
            decayed = min(loop.frames / su.frames_total, 1.0) * float(su.algo.actor_lr_decay)
            su.agent.set_actor_lr_scale(1.0 - decayed)
        if su.prior is not None and loop.updates == 0:  # the jump-start's behaviour cloning
            from usv_marl.agents.prior import imitate

            imitate(su.agent, su.rb.sample, su.prior, int(su.algo.prior_fit_updates))
            su.agent.restart_average()  # the average (if any) starts at the cloned actor
        for _ in range(su.updates_per_step):
            losses = su.agent.update(su.rb.sample(), actor=loop.updates >= critic_only)
            loop.updates += 1
        self.watch.add("update", time.perf_counter() - tic)
        if board is not None and self.steps % LOG_EVERY_STEPS == 0:
            board.scalars(
                "loss",
                {
                    "actor": float(losses["loss_actor"].detach()),
                    "critic": float(losses["loss_critic"].detach()),
                    "q_value": float(losses["q_value"].detach().mean()),
                },
                loop.frames,
            )
            board.scalar("train/exploration_sigma", su.agent.exploration_scale(), loop.frames)

    def evaluate(self) -> None:
        """The live evaluation when it is due; with ``select: best`` the validation, keeping the
        agent state of the best; the throughput scalars."""
        cfg, stage, loop, board, su = self.cfg, self.stage, self.loop, self.board, self.su
        frames, done = loop.frames, loop.frames >= su.frames_total
        if frames >= loop.next_eval or done:
            loop.next_eval += self.eval_every
            tic = time.perf_counter()
            loop.last_eval = self.live(su.agent.policy)
            self.watch.add("eval", time.perf_counter() - tic)
            _convenience(_log_eval, board, self.task, loop.last_eval, frames, stage.name, cfg)
            key = (
                "cross_track_rmse_after_25s"
                if self.task == "path_following"
                else "alpha_error_mean_after_15s_deg"
            )
            self.bar.set_postfix(
                {key.split("_after")[0]: loop.last_eval[key], "ret": _mean(loop.history[-20:])}
            )
        if stage.select != "last" and (frames >= loop.next_val or done):
            loop.next_val += cfg.budget.validation_every_frames
            tic = time.perf_counter()
            v = {**validate_actor(cfg, stage, su.agent.policy, su.pf_heading), "frames": frames}
            self.watch.add("eval", time.perf_counter() - tic)
            loop.validations.append(v)
            if loop.best_validation() is v:
                loop.best_state = copy.deepcopy(su.agent.state_dict())
            if board is not None:
                board.scalars(
                    "validation",
                    {k: x for k, x in v.items() if k not in ("frames", "score")},
                    frames,
                )
        if board is not None and (self.steps % LOG_EVERY_STEPS == 0 or done):
            board.scalars("throughput", self.watch.interval(frames, loop.updates), frames)

    def checkpoint(self, td: TensorDict, signum: int | None) -> None:
        """Every ``budget.checkpoint_every_frames``, and when a signal arrived: everything the
        loop needs to continue exactly (``stage_last.pt``); after a signal, ``Interrupted``."""
        loop, su, b = self.loop, self.su, self.cfg.budget
        interrupted = signum is not None
        if not ((loop.frames >= loop.next_ckpt or interrupted) and loop.frames < su.frames_total):
            return
        if loop.frames >= loop.next_ckpt:
            loop.next_ckpt += b.checkpoint_every_frames
        state = replace(
            loop, last_eval=_public(loop.last_eval), wall_s=time.perf_counter() - self.t0
        )
        _save_stage(
            self.stage_dir,
            su.agent,
            self.task,
            su.obs_dim,
            su.obs_scale,
            self.cfg,
            self.stage,
            loop.frames,
            loop.updates,
            final=False,
            resume=_resume_payload(state, td, su.env, su.rb, su.nstep),
        )
        if interrupted:
            raise Interrupted(signum, self.resume_checkpoint, loop.frames)

    def finish(self) -> StageResult:
        """Hand on the stage's policy (the last, or with ``select: best`` the best validated),
        write stage.pt, actor.pt, metrics.json and the GIF, and close the TensorBoard run."""
        self.bar.close()
        cfg, stage, stage_dir, loop, su, board = (
            self.cfg,
            self.stage,
            self.stage_dir,
            self.loop,
            self.su,
            self.board,
        )
        frames, updates, task = loop.frames, loop.updates, self.task
        wall = time.perf_counter() - self.t0
        last_eval, selection = loop.last_eval, {}
        if stage.select != "last":
            # hand on the best-validated policy (all of the agent: the next stage transfers it)
            best = loop.best_validation()
            selection = {
                "selected_frames": best["frames"],
                "validation_selected": best,
                "validations": loop.validations,
            }
            if best["frames"] != frames:
                su.agent.load_state_dict(loop.best_state)
                last_eval = self.live(su.agent.policy)
            print(
                f"[{stage.name}] selected the policy of {best['frames']} frames "
                f"(validation score {best['score'] if 'score' in best else best['return']})",
                file=sys.stderr,
            )
        if su.agent.average is not None:
            # hand on the average; the online actor is kept beside it, with its live evaluation
            about = {"stage": stage.name, "frames": selection.get("selected_frames", frames)}
            online = actor_payload(
                su.agent, task, su.obs_dim, su.obs_scale, {**about, "online": True}
            )
            atomic_save(online, stage_dir / "actor_online.pt")
            selection["online_actor"] = _public(self.live(su.agent.actor))
            su.agent.hand_on_average()
        metrics = _public(last_eval) or {}
        metrics.update(selection)
        if task == "formation":
            metrics["pf_checkpoint"] = str(self.pf_checkpoint)
        shares = self.watch.shares()  # of the wall-clock since this run (re)started the stage
        metrics.update(
            frames=frames,
            updates=updates,
            wall_s=wall,
            mean_return_last_20=_mean(loop.history[-20:]),
            time_share=shares,
        )
        check_finite_metrics(metrics)
        ck, actor_ck = _save_stage(
            stage_dir,
            su.agent,
            task,
            su.obs_dim,
            su.obs_scale,
            cfg,
            stage,
            frames,
            updates,
            final=True,
            metrics=metrics,
            actor_frames=selection.get("selected_frames"),
        )
        (stage_dir / "metrics.json").write_text(json.dumps(metrics, indent=2))
        if task == "path_following":  # for a later stage's algorithm.transfer_replay
            save_replay(su.rb, su.nstep, stage.reward.sigma_y, stage_dir / REPLAY_FILE)
        self.resume_checkpoint.unlink(missing_ok=True)  # stage.pt now holds its result
        gif = (
            _convenience(_stage_gif, stage_dir, task, last_eval, cfg)
            if cfg.live_eval.gif and last_eval
            else None
        )
        if board is not None:
            final = {
                k: v
                for k, v in metrics.items()
                if isinstance(v, (int, float)) and not isinstance(v, bool)
            }
            final.update({f"time_share_{k}": v for k, v in shares.items()})
            board.finish(
                final, frames, {"gif": str(gif) if gif else "", "stage_dir": str(stage_dir)}
            )
        return StageResult(stage.name, stage_dir, ck, actor_ck, metrics)


def _convenience(fn, *args):
    """Run a figure or GIF maker; a failure (matplotlib, Pillow) is one warning line, never the
    end of a stage."""
    try:
        return fn(*args)
    except Exception as e:
        print(
            f"usv_marl.train: warning: {fn.__name__.strip('_')} failed ({type(e).__name__}: {e}); "
            "the stage's results are unaffected",
            file=sys.stderr,
        )
        return None


def episode_bookkeeping(loop: LoopState, td, g: str, task: str, board, frames: int) -> None:
    """Episode returns and, for path following, the reward's parts that the env reports
    (``(g, "info", PF_REWARD_PARTS)``, of the group's first agent), logged as episodes end."""
    E = loop.ep_ret.shape[0]
    if task == "path_following":
        info = td["next", g, "info"]
        loop.ep_parts += torch.stack([info[k][:, 0] for k in PF_REWARD_PARTS], -1)
    loop.ep_ret += td["next", g, "reward"].reshape(E, -1).mean(-1)
    done = td["next", "done"].reshape(E)
    if done.any():
        for i in done.nonzero().flatten().tolist():
            loop.history.append(float(loop.ep_ret[i]))
            if board is not None:
                board.scalar("train/episode_reward", float(loop.ep_ret[i]), frames)
                if task == "path_following":
                    for k, name in enumerate(PF_REWARD_PARTS):
                        board.scalar(f"train/episode_{name}", float(loop.ep_parts[i, k]), frames)
        loop.ep_ret[done] = 0.0
        loop.ep_parts[done] = 0.0


PF_EVAL_SCALARS = (
    "cross_track_rmse_after_25s",
    "command_total_variation",
    "mean_reward_target",
    "episodes_converged_fraction",
    "episodes_rmse_after_25s_median",
)
FORMATION_EVAL_SCALARS = (
    "alpha_error_mean_after_15s_deg",
    "formation_time_s",
    "recovery_time_s",
    "max_alpha_error_after_formed_deg",
)


def _log_eval(board, task: str, ev: dict, frames: int, name: str, cfg) -> None:
    """The live evaluation's scalars (``eval/``) and its figure."""
    if board is None:
        return
    from usv_marl import plotting

    keys = PF_EVAL_SCALARS if task == "path_following" else FORMATION_EVAL_SCALARS
    board.scalars("eval", {k: ev.get(k) for k in keys if ev.get(k) is not None}, frames)
    s = ev["_series"]
    if task == "path_following":
        sc = cfg.scenario.path
        board.figure(
            "eval/trajectory",
            plotting.pf_trajectory_figure(
                s, list(sc.start), list(sc.end), f"{name}: {cfg.scenario.name} at {frames} frames"
            ),
            frames,
        )
    else:
        board.figure(
            "eval/formation",
            plotting.formation_figure(s, f"{name}: {cfg.eval_formation.name} at {frames} frames"),
            frames,
        )


def _stage_gif(stage_dir: Path, task: str, ev: dict, cfg) -> Path:
    """``fleet.gif`` of the stage's final evaluation, one frame a second of simulated time."""
    import numpy as np

    from usv_marl.envs.render import frames_of_series, save_gif

    s = ev["_series"]
    every = max(1, int(round(1.0 / cfg.sim.dt)))
    if task == "path_following":
        sc = cfg.scenario.path
        paths = np.array([[list(sc.start), list(sc.end)]], dtype=float)
        frames = frames_of_series(s, paths, ["vessel"], every, title=cfg.scenario.name)
    else:
        N = s["alpha_e"].shape[1]
        frames = frames_of_series(
            s,
            s["paths"],
            ["leader"] + [f"follower_{i}" for i in range(N)],
            every,
            alpha_d=s["alpha_d"],
            title=cfg.eval_formation.name,
        )
    return Path(save_gif(frames, stage_dir / "fleet.gif", fps=10))


def _public(ev: dict | None) -> dict | None:
    return None if ev is None else {k: v for k, v in ev.items() if not k.startswith("_")}


def _resume_payload(st: LoopState, td: TensorDict, env, rb, nstep: NStep) -> dict:
    """What a resumed run needs beyond the agent: env state and RNG, the pending batched
    tensordict, the n-step window, the whole replay buffer, the torch RNG and the loop's
    counters. The same seed then continues bit for bit (tests/test_resume.py)."""
    return {
        "loop": {
            "frames": st.frames,
            "updates": st.updates,
            "next_eval": st.next_eval,
            "next_ckpt": st.next_ckpt,
            "ep_ret": st.ep_ret,
            "ep_parts": st.ep_parts,
            "history": torch.tensor(st.history, dtype=torch.float64),
            "last_eval": json.dumps(st.last_eval),
            "wall_s": st.wall_s,
            "next_val": st.next_val,
            "validations": json.dumps(st.validations),
        },
        "best_state": st.best_state,
        "td": td.state_dict(),
        "nstep_window": [w.state_dict() for w in nstep.window],
        "replay_buffer": rb.state_dict(),
        "env": env.task.state_dict(),
        "rng_torch": torch.get_rng_state(),
    }


def restore_checkpoint(path: Path, agent, env, rb, nstep: NStep, st: LoopState) -> TensorDict:
    """Load a resume checkpoint written by ``_save_stage(..., resume=...)`` into fresh objects."""
    from usv_marl.agents.checkpoint import CheckpointError

    ck = safe_load(path)
    r = ck.get("resume")
    if r is None:
        raise CheckpointError(
            f"checkpoint {path} has no resume state (written by an older version); delete it or pass resume=false"
        )
    try:
        agent.load_state_dict(ck["agent"])
        rb.load_state_dict(r["replay_buffer"])
        env.task.load_state_dict(r["env"])
    except (KeyError, RuntimeError, ValueError) as e:
        raise CheckpointError(
            f"checkpoint {path} does not match this stage's config ({str(e).splitlines()[0][:160]})"
        ) from None

    def td_of(sd):
        t = TensorDict()
        t.load_state_dict(sd, strict=False)
        return t.to(env.device)

    nstep.window = [td_of(w) for w in r["nstep_window"]]
    lp = r["loop"]
    st.frames, st.updates, st.next_eval, st.next_ckpt = (
        int(lp[k]) for k in ("frames", "updates", "next_eval", "next_ckpt")
    )
    st.ep_ret, st.ep_parts = lp["ep_ret"], lp["ep_parts"]
    st.history, st.last_eval, st.wall_s = (
        lp["history"].tolist(),
        json.loads(lp["last_eval"]),
        float(lp["wall_s"]),
    )
    st.next_val, st.validations = (
        int(lp.get("next_val", st.next_val)),
        json.loads(lp.get("validations", "[]")),
    )
    st.best_state = r.get("best_state")
    torch.set_rng_state(r["rng_torch"])
    return td_of(r["td"])


def _mean(x) -> float | None:
    return float(sum(x) / len(x)) if x else None  # None: no episode has ended yet


def _save_stage(
    d: Path,
    agent,
    task,
    obs_dim,
    obs_scale,
    cfg,
    stage,
    frames,
    updates,
    final: bool,
    metrics=None,
    resume=None,
    actor_frames=None,
):
    """stage.pt (or stage_last.pt) and, when final, actor.pt; ``actor_frames``: the frames of the
    policy handed on when it is not the last (select: best), recorded in the actor checkpoint."""
    actor = actor_payload(
        agent, task, obs_dim, obs_scale, {"stage": stage.name, "frames": actor_frames or frames}
    )
    payload = {
        "format": 1,
        "kind": "stage",
        "task": task,
        "algorithm": agent.cfg.name,
        "critic_inputs": [list(k) for k in agent.critic.in_keys[1:-1]],
        "agent": agent.state_dict(),
        "actor_checkpoint": actor,
        "counters": {"frames": frames, "updates": updates},
        "config": OmegaConf.to_yaml(with_stage(cfg, stage)),  # as this stage trained
        "stage": OmegaConf.to_yaml(stage),
        "metrics": json.dumps(metrics or {}),
    }
    if resume is not None:
        payload["resume"] = resume
    ck = atomic_save(payload, d / ("stage.pt" if final else "stage_last.pt"))
    actor_ck = atomic_save(actor, d / "actor.pt") if final else None
    return ck, actor_ck

"""``python -m usv_marl.bench``: speed figures, as JSON lines (one figure per line).

Every figure carries torch's version, the thread count and the CPU's model (``lscpu``).
Ratios are against a baseline measured in the same run (e.g. the compiled step against the
eager step, a batch against batch 1). Figure names are stable; later issues add figures.

    python -m usv_marl.bench                 # everything
    python -m usv_marl.bench --only core     # one group
    python -m usv_marl.bench --quick         # fewer repetitions; no compiled core or learner, no start-up runs
    python -m usv_marl.bench --only envs     # the envs beside MPE2 and VMAS (make bench installs them)
    python -m usv_marl.bench --only roofline # the compiled core against its bandwidth and compute bounds
    python -m usv_marl.bench --only curriculum            # opt-in: pf_source + pf_target from scratch (minutes)
    python -m usv_marl.bench --only curriculum_formation  # opt-in: the whole formation curriculum
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from usv_marl.config import (
    ControllerConfig,
    DisturbanceConfig,
    SimConfig,
    UncertaintyConfig,
    VesselConfig,
)
from usv_marl.core import make_core
from usv_marl.provenance import cpu_model

BATCHES = (1, 64, 4096, 65536)


def _emit(rec: dict) -> dict:
    rec = {
        **rec,
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "cpu": cpu_model(),
    }
    print(json.dumps(rec), flush=True)
    return rec


def _bench_core(batch: int, compile: bool, device: str = "cpu", check_finite: bool = True):
    """(core, u_d, r_d): the benchmark's core of ``batch`` vessels (the default vessel,
    controller, disturbance and uncertainty) and its commands."""
    core = make_core(
        VesselConfig(),
        ControllerConfig(),
        SimConfig(compile=compile, device=device, check_finite=check_finite),
        (batch,),
        DisturbanceConfig(),
        UncertaintyConfig(),
    )
    core.reset(0.0, -10.0, 0.0, 0.5)
    g = torch.Generator(device="cpu").manual_seed(0)
    u_d = (torch.rand(batch, generator=g) * 2.0).to(device)
    r_d = (torch.rand(batch, generator=g) - 0.5).to(device)
    return core, u_d, r_d


def time_core(
    batch: int, compile: bool, min_time: float = 1.0, device: str = "cpu", check_finite: bool = True
) -> float:
    """Closed-loop vehicle-steps/s: disturbance + RBF controller + saturation + RK4."""
    core, u_d, r_d = _bench_core(batch, compile, device, check_finite)
    for _ in range(3):  # warm-up (and compilation)
        core.step(u_d, r_d)
    n, el = 0, 0.0
    while el < min_time:
        k = max(1, n)
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        for _ in range(k):
            core.step(u_d, r_d)
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        el += time.perf_counter() - t0
        n += k
    return batch * n / el


def bench_core(quick: bool = False, device: str = "cpu") -> list[dict]:
    out = []
    base = None
    eager = {}
    for b in BATCHES:
        v = time_core(b, False, 0.3 if quick else 1.0, device)
        eager[b] = v
        base = base or v
        out.append(
            _emit(
                {
                    "name": "core_closed_loop_vehicle_steps_per_s",
                    "batch": b,
                    "compiled": False,
                    "value": v,
                    "unit": "vehicle-steps/s",
                    "device": device,
                    "ratio_vs_batch1_eager": v / base,
                }
            )
        )
    if not quick:
        for b in BATCHES:
            v = time_core(b, True, 1.0, device)
            out.append(
                _emit(
                    {
                        "name": "core_closed_loop_vehicle_steps_per_s",
                        "batch": b,
                        "compiled": True,
                        "value": v,
                        "unit": "vehicle-steps/s",
                        "device": device,
                        "ratio_vs_eager_same_batch": v / eager[b],
                        "ratio_vs_batch1_eager": v / base,
                    }
                )
            )
    return out


def bench_roofline(quick: bool = False, device: str = "cpu", batch: int = 65536) -> list[dict]:
    """The compiled core at ``batch`` against what bounds it (usv_marl/roofline.py): the work of
    a vehicle-step, the machine's bandwidth and elementwise rates measured in this run, and
    the bandwidth and compute bounds they give."""
    from usv_marl.roofline import account, machine_rates, step_work

    rates = machine_rates(quick)
    out = [_emit({"name": "machine_rates", **rates, "device": "cpu"})]
    measured = time_core(batch, True, 0.3 if quick else 1.0, "cpu")
    work = step_work(*_bench_core(batch, False, "cpu"))
    out.append(
        _emit(
            {
                "name": "core_roofline",
                "batch": batch,
                "value": measured,
                "unit": "vehicle-steps/s (compiled core)",
                "bytes_per_vehicle_step": work["bytes"],
                "elementwise_ops_per_vehicle_step": work["ops"],
                "transcendental_per_vehicle_step": work["transcendental"],
                **account(work, rates, measured),
            }
        )
    )
    return out


def bench_finite_check(quick: bool = False, device: str = "cpu") -> list[dict]:
    """What the always-on non-finite state check (``sim.check_finite``, on by default) costs:
    the core and both envs with it on against off, measured alternately in the same run
    (the best of 5 alternations of each, to keep noise out of the ratio). The eager step: in
    the compiled one (the envs' default) the check is a flag of the step's graph."""
    from usv_marl.envs.throughput import pettingzoo_rate, torchrl_rate

    reps = 1 if quick else 5
    cases = [
        (f"core_batch{b}", lambda on, b=b: time_core(b, False, 0.3 if quick else 1.0, device, on))
        for b in (1, 4096, 65536)
    ]
    eager = lambda on: {"sim": {"compile": False, "check_finite": on}}
    cases += [
        ("pettingzoo_env", lambda on: pettingzoo_rate(300 if quick else 2000, eager(on))["value"]),
        (
            "torchrl_env_4096",
            lambda on: torchrl_rate(4096, 20 if quick else 100, eager(on), device)["value"],
        ),
    ]
    out = []
    for name, fn in cases:
        best = {True: 0.0, False: 0.0}
        for _ in range(reps):
            for on in (False, True):
                best[on] = max(best[on], fn(on))
        out.append(
            _emit(
                {
                    "name": "finite_check_cost",
                    "case": name,
                    "value": best[True],
                    "value_unchecked": best[False],
                    "unit": "steps/s",
                    "device": device,
                    "ratio_checked_vs_unchecked": best[True] / best[False],
                }
            )
        )
    return out


def _plain_ddpg(agent):
    """The same networks (deep copies of the agent's) updated with plain PyTorch: the baseline
    (with the agent's optimiser, so that the ratio measures TorchRL's loss and soft update)."""
    import copy

    from usv_marl.agents.actor_critic import make_adam

    actor = copy.deepcopy(agent.actor.module[0].module)  # obs scale + MLP -> pre-tanh
    critic = copy.deepcopy(agent.critic.module)
    actor_t, critic_t = copy.deepcopy(actor), copy.deepcopy(critic)
    lo, hi = agent.low, agent.high
    squash = lambda x: lo + (hi - lo) * (torch.tanh(x) + 1) / 2
    c = agent.cfg
    gamma, tau = c.gamma, c.tau
    oa = make_adam(actor.parameters(), c.actor_lr, c, agent.device)
    oc = make_adam(critic.parameters(), c.critic_lr, c, agent.device)
    params = list(actor.parameters()) + list(critic.parameters())
    targets = list(actor_t.parameters()) + list(critic_t.parameters())

    def td_target(b):
        o2, r, term = b["next", "observation"], b["next", "reward"], b["next", "terminated"].float()
        with torch.no_grad():
            return r + gamma * (1 - term) * critic_t(o2, squash(actor_t(o2)))

    def update(b):
        o, a = b["observation"], b["action"]
        lc = ((critic(o, a) - td_target(b)) ** 2).mean()
        oc.zero_grad()
        lc.backward()
        oc.step()
        la = -critic(o, squash(actor(o))).mean()
        oa.zero_grad()
        la.backward()
        oa.step()
        with torch.no_grad():
            torch._foreach_lerp_(targets, params, tau)

    def forward(b):  # the same loss forward without backward or steps (for the breakdown)
        o, a = b["observation"], b["action"]
        return ((critic(o, a) - td_target(b)) ** 2).mean(), -critic(o, squash(actor(o))).mean()

    update.forward = forward
    return update


def bench_ddpg(quick: bool = False, device: str = "cpu") -> list[dict]:
    """DDPG updates/s of the training loop's agent (TorchRL DDPGLoss + SoftUpdate) against
    a plain-PyTorch update of the same 400-300 networks, batch 128, in the same run."""
    from dataclasses import replace

    from tensordict import TensorDict
    from torchrl.objectives import SoftUpdate

    from usv_marl.agents.actor_critic import ActorCriticAgent
    from usv_marl.config import AlgorithmConfig

    cfg = AlgorithmConfig()
    agent = ActorCriticAgent(cfg, 6, [-0.5], [0.5], cfg.pf_obs_scale, device)
    B = cfg.batch_size
    g = torch.Generator().manual_seed(0)
    r = lambda *s: torch.randn(*s, generator=g).to(device)
    batch = TensorDict(
        {
            "observation": r(B, 6),
            "action": (torch.rand(B, 1, generator=g) - 0.5).to(device),
            "next": TensorDict(
                {
                    "observation": r(B, 6),
                    "reward": r(B, 1),
                    "done": torch.zeros(B, 1, dtype=torch.bool, device=device),
                    "terminated": torch.zeros(B, 1, dtype=torch.bool, device=device),
                },
                [B],
            ),
        },
        [B],
        device=device,
    )
    plain = _plain_ddpg(agent)
    n = 50 if quick else 300

    def rates(*fns):
        """Calls per second of each of ``fns``, best of three rounds, the rounds interleaved
        (A B A B A B) so that a drift of the host's speed during the run (seen here: the same
        baseline 30 % faster a minute later) reaches every figure of a ratio alike."""
        for fn in fns:
            for _ in range(10):
                fn(batch)
        best = [0.0] * len(fns)
        for _ in range(3):
            for i, fn in enumerate(fns):
                t0 = time.perf_counter()
                for _ in range(n):
                    fn(batch)
                best[i] = max(best[i], n / (time.perf_counter() - t0))
        return best

    ours, base = rates(agent.update, plain)
    out = [
        _emit(
            {
                "name": "ddpg_updates_per_s",
                "impl": "plain_pytorch",
                "value": base,
                "unit": "updates/s",
                "batch": B,
            }
        ),
        _emit(
            {
                "name": "ddpg_updates_per_s",
                "impl": "usv_marl_torchrl",
                "config": "default",
                "value": ours,
                "unit": "updates/s",
                "batch": B,
                "ratio_vs_plain_pytorch": ours / base,
            }
        ),
    ]
    # where the difference goes: the loss forward (TorchRL's DDPGLoss swaps functional parameters
    # into the modules and moves TensorDicts; both compute the same 15 matmuls) and the soft update
    fwd_ours, fwd_plain = rates(agent.loss, plain.forward)
    stock = SoftUpdate(
        ActorCriticAgent(cfg, 6, [-0.5], [0.5], cfg.pf_obs_scale, device).loss, tau=cfg.tau
    )
    # ForeachSoftUpdate, and TorchRL's own step on another agent's networks
    soft, soft_stock = rates(lambda b: agent.target.step(), lambda b: stock.step())
    out.append(
        _emit(
            {
                "name": "ddpg_update_breakdown_ms",
                "batch": B,
                "unit": "ms",
                "update_torchrl": 1e3 / ours,
                "update_plain": 1e3 / base,
                "loss_forward_torchrl": 1e3 / fwd_ours,
                "loss_forward_plain": 1e3 / fwd_plain,
                "soft_update_foreach": 1e3 / soft,
                "soft_update_torchrl_stock": 1e3 / soft_stock,
            }
        )
    )
    # algorithm.fused_adam=true: the fused Adam kernel, in the agent and in its plain baseline
    fa = ActorCriticAgent(replace(cfg, fused_adam=True), 6, [-0.5], [0.5], cfg.pf_obs_scale, device)
    plain_f = _plain_ddpg(fa)
    ours_f, base_f, ours_fd = rates(fa.update, plain_f, agent.update)
    out.append(
        _emit(
            {
                "name": "ddpg_updates_per_s",
                "impl": "usv_marl_torchrl_fused_adam",
                "value": ours_f,
                "unit": "updates/s",
                "batch": B,
                "ratio_vs_plain_pytorch": ours_f / base_f,
                "plain_pytorch_fused_adam": base_f,
                "ratio_vs_default": ours_f / ours_fd,
            }
        )
    )
    # the default's multi-tensor Adam against PyTorch's CPU default, a loop over the tensors
    # (the same steps bit for bit: tests/test_train.py)
    la = ActorCriticAgent(cfg, 6, [-0.5], [0.5], cfg.pf_obs_scale, device)
    for o in (la.opt_actor, la.opt_critic):
        for group in o.param_groups:
            group["foreach"] = False
    ours_d, ours_l = rates(agent.update, la.update)
    out.append(
        _emit(
            {
                "name": "ddpg_updates_per_s",
                "impl": "usv_marl_torchrl_loop_adam",
                "value": ours_l,
                "unit": "updates/s",
                "batch": B,
                "ratio_default_vs_this": ours_d / ours_l,
            }
        )
    )
    # algorithm.compile=true: the whole update (losses, backward, Adam, targets) as one graph
    if not quick:
        comp = ActorCriticAgent(
            replace(cfg, compile=True), 6, [-0.5], [0.5], cfg.pf_obs_scale, device
        )
        t0 = time.perf_counter()
        comp.update(batch)  # eager: Adam creates its state
        comp.update(batch)  # traced and compiled (with this run's kernel cache)
        warm = time.perf_counter() - t0  # the first two updates: the compile's cost
        ours_c, base2 = rates(comp.update, plain)  # the baseline again, beside it
        out.append(
            _emit(
                {
                    "name": "ddpg_updates_per_s",
                    "impl": "usv_marl_torchrl_compiled",
                    "config": "algorithm.compile=true",
                    "value": ours_c,
                    "unit": "updates/s",
                    "batch": B,
                    "compile_s": warm,
                    "ratio_vs_plain_pytorch": ours_c / base2,
                    "plain_pytorch_rerun": base2,
                    "fell_back": comp._traced.fell_back,
                }
            )
        )
        # TD3 (twin critics, a critic-only update and one with the actor step: two graphs)
        td3 = replace(cfg, name="td3", policy_delay=2)
        eager3 = ActorCriticAgent(td3, 6, [-0.5], [0.5], cfg.pf_obs_scale, device)
        comp3 = ActorCriticAgent(
            replace(td3, compile=True), 6, [-0.5], [0.5], td3.pf_obs_scale, device
        )
        t0 = time.perf_counter()
        for _ in range(4):  # eager until both Adams hold state, then each graph traced once
            comp3.update(batch)
        warm3 = time.perf_counter() - t0
        e3, c3 = rates(eager3.update, comp3.update)
        out.append(
            _emit(
                {
                    "name": "td3_updates_per_s",
                    "impl": "usv_marl_torchrl_compiled",
                    "value": c3,
                    "unit": "updates/s",
                    "batch": B,
                    "compile_s": warm3,
                    "eager": e3,
                    "ratio_vs_eager": c3 / e3,
                    "fell_back": comp3._traced.fell_back,
                }
            )
        )
    return out


def bench_curriculum(
    quick: bool = False, device: str = "cpu", experiment: str = "pf_target"
) -> list[dict]:
    """Wall-clock of a whole default-budget curriculum from scratch (``cache=false``, a fresh
    runs_dir), per stage and in total, against the issue's goals, and the same curriculum with
    the compiled update (``algorithm.compile=true``) right after it: its ratio to the default
    includes every compile (opt-in: minutes)."""
    import json
    import subprocess
    import sys
    import tempfile

    goal = {"pf_target": 300.0, "formation": 600.0}.get(experiment)

    def train(*extra: str) -> tuple[float, dict]:
        with tempfile.TemporaryDirectory() as d:
            cmd = [
                sys.executable,
                "-m",
                "usv_marl.train",
                f"+experiment={experiment}",
                "cache=false",
                f"runs_dir={d}",
                f"hydra.run.dir={d}/out",
                "progress=false",
                f"device={device}",
                f"threads={torch.get_num_threads()}",
                *extra,
            ]
            if quick:
                cmd += [
                    "budget.pf_frames=4000",
                    "budget.pf_transfer_frames=2000",
                    "budget.formation_frames=4000",
                    "live_eval.points=1",
                ]
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, capture_output=True)
            total = time.perf_counter() - t0
            return total, json.loads((Path(d) / "out" / "train_summary.json").read_text())

    total, summary = train()
    out = [
        _emit(
            {
                "name": "curriculum_stage_wall_s",
                "config": "default",
                "experiment": experiment,
                "stage": st["name"],
                "value": st["metrics"]["wall_s"],
                "unit": "s",
            }
        )
        for st in summary["stages"]
    ]
    rec = {
        "name": "curriculum_wall_s",
        "config": "default",
        "experiment": experiment,
        "value": total,
        "unit": "s",
        "quick": quick,
        "threads": torch.get_num_threads(),
    }
    if goal and not quick:
        rec |= {"goal_s": goal, "ratio_vs_goal": total / goal}
    if not quick:
        compiled, _ = train("algorithm.compile=true")
        rec |= {"compiled_update_s": compiled, "compiled_update_speedup": total / compiled}
    out.append(_emit(rec))
    return out


def bench_live_eval(quick: bool = False, device: str = "cpu") -> list[dict]:
    """What the live evaluation of training costs (default config): one evaluation, path
    following (the scenario plus ``live_eval.episodes`` episodes in one batch, against the
    scenario alone) and formation, against one batched training step (env step, replay-buffer
    write and the budget's updates) measured here; and the projected share of a default stage's
    wall-clock, points x evaluation / (points x evaluation + steps x training step)."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from usv_marl.config import TASK_GROUP, register_configs
    from usv_marl.episodes import zero_other_groups
    from usv_marl.live_eval import FormationLiveEval, PFLiveEval
    from usv_marl.stage_loop import group_transitions, setup_stage

    register_configs()
    with initialize_config_dir(
        config_dir=str(Path(__file__).resolve().parents[1] / "conf"), version_base="1.3"
    ):
        cfg = compose(
            "train", overrides=["+experiment=formation", f"device={device}", f"sim.device={device}"]
        )

    def step_time(stage, n: int) -> tuple:
        """(seconds per batched training step of the stage, its setup)."""
        su = setup_stage(cfg, stage, None, None)
        env, agent, rb, g = su.env, su.agent, su.rb, TASK_GROUP[stage.task]
        td = env.reset()

        def one_step(learn: bool):
            nonlocal td
            with torch.no_grad():
                td[g] = agent.explore(td[g].exclude("action"))
                zero_other_groups(env, td, g)
            td, nxt = env.step_and_maybe_reset(td)
            rb.extend(group_transitions(td, g))
            if learn:
                for _ in range(su.updates_per_step):
                    agent.update(rb.sample())
            td = nxt

        for _ in range(max(1, -(-su.algo.batch_size // cfg.budget.num_envs))):
            one_step(False)  # enough experience for a batch
        t0 = time.perf_counter()
        for _ in range(n):
            one_step(True)
        return (time.perf_counter() - t0) / n, su

    def timed(fn):
        t0 = time.perf_counter()
        fn()
        return time.perf_counter() - t0

    n = 10 if quick else 40
    pf_stage, f_stage = cfg.curriculum.stages[0], cfg.curriculum.stages[-1]
    step_s, su = step_time(pf_stage, n)
    pf = PFLiveEval(cfg)
    pf_s = timed(lambda: pf(su.agent.actor))
    alone = PFLiveEval(OmegaConf.merge(cfg, {"live_eval": {"episodes": 0}}))
    alone_s = timed(lambda: alone(su.agent.actor))
    out = [
        _emit(
            {
                "name": "live_eval_pf_s",
                "value": pf_s,
                "unit": "s",
                "episodes": int(cfg.live_eval.episodes),
                "duration_s": float(cfg.scenario.duration),
                "vs_scenario_alone": pf_s / alone_s,
                "scenario_alone_s": alone_s,
                "vs_training_step": pf_s / step_s,
            }
        )
    ]
    out.append(
        _emit(
            {
                "name": "training_step_s",
                "stage": "pf_source",
                "value": step_s,
                "unit": "s",
                "num_envs": int(cfg.budget.num_envs),
                "updates_per_step": su.updates_per_step,
            }
        )
    )
    rows = [
        ("pf_source", cfg.budget.pf_frames, pf_s, step_s),
        ("pf_target", cfg.budget.pf_transfer_frames, pf_s, step_s),
    ]
    if not quick:  # the formation stage: the shipped PFACN steers, an untrained FACN
        f_step_s, fsu = step_time(f_stage, n)
        form = FormationLiveEval(cfg, fsu.pf_heading)
        form_s = timed(lambda: form(fsu.agent.actor))
        out.append(
            _emit(
                {
                    "name": "live_eval_formation_s",
                    "value": form_s,
                    "unit": "s",
                    "duration_s": float(cfg.eval_formation.duration),
                    "vs_training_step": form_s / f_step_s,
                }
            )
        )
        out.append(
            _emit(
                {
                    "name": "training_step_s",
                    "stage": "formation",
                    "value": f_step_s,
                    "unit": "s",
                    "num_envs": int(cfg.budget.num_envs),
                    "updates_per_step": fsu.updates_per_step,
                }
            )
        )
        followers = len(cfg.env.formation_followers)
        rows.append(("formation", cfg.budget.formation_frames // followers, form_s, f_step_s))
    points = int(cfg.live_eval.points)
    for name, frames, ev_s, st_s in rows:
        train_s = frames / cfg.budget.num_envs * st_s
        out.append(
            _emit(
                {
                    "name": "live_eval_share_projected",
                    "stage": name,
                    "value": points * ev_s / (points * ev_s + train_s),
                    "points": points,
                    "unit": "fraction of the stage's wall-clock",
                }
            )
        )
    return out


GROUPS = {
    "core": bench_core,
    "ddpg": bench_ddpg,
    "finite_check": bench_finite_check,
    "live_eval": bench_live_eval,
    "roofline": bench_roofline,
}
OPT_IN = {  # minutes each: only with --only
    "curriculum": bench_curriculum,
    "curriculum_formation": lambda quick=False, device="cpu": bench_curriculum(
        quick, device, "formation"
    ),
}


def _register_optional_groups() -> None:
    try:  # the environments' figures (usv_marl.envs)
        from usv_marl.envs.throughput import bench_envs

        GROUPS["envs"] = lambda quick=False, device="cpu": [
            _emit(r) for r in bench_envs(quick=quick)
        ]
    except ImportError:
        pass


def main(argv=None) -> None:
    _register_optional_groups()
    ap = argparse.ArgumentParser(
        prog="python -m usv_marl.bench", description=__doc__.splitlines()[0]
    )
    ap.add_argument(
        "--only",
        default="",
        help=f"comma-separated groups ({', '.join(GROUPS)}; opt-in: {', '.join(OPT_IN)})",
    )
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    a = ap.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    names = [g for g in a.only.split(",") if g] or list(GROUPS)
    every = GROUPS | OPT_IN
    for g in names:
        if g not in every:
            ap.error(f"unknown group {g!r} (known: {', '.join(every)})")
        every[g](quick=a.quick, device=a.device)


if __name__ == "__main__":
    main()

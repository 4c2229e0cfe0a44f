"""DDPG training: configs, checkpoints, transfer, and a short run that must learn."""

import copy
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from tests.conftest import CONF_DIR
from usv_marl.agents.checkpoint import CheckpointError, atomic_save, load_actor, safe_load
from usv_marl.config import ConfigError, register_configs, validate_train

ROOT = Path(__file__).resolve().parents[1]
register_configs()


def train_cfg(*overrides):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose("train", overrides=list(overrides))


def stage_keys(*overrides) -> list[str]:
    """The cache key of every stage of ``train_cfg(*overrides)``, each under the same parent."""
    from usv_marl.train import stage_key

    c = train_cfg(*overrides)
    return [stage_key(c, st, "parent") for st in c.curriculum.stages]


@pytest.mark.parametrize(
    "overrides,key",
    [
        (["+experiment=pf_source", "budget.tau=0"], "^budget.tau: must be in"),
        # one key: in training algorithm.tau follows budget.tau
        (["+experiment=pf_source", "algorithm.tau=0.01"], "^algorithm.tau: follows budget.tau"),
        (["+experiment=pf_source", "algorithm.noise=brown"], "algorithm.noise"),
        (["+experiment=pf_source", "algorithm.actor_average_rate=1"], "^algorithm.actor_average"),
        (["+experiment=pf_source", "algorithm.actor_rate_penalty=-1"], "^algorithm.actor_rate_pen"),
        (["+experiment=pf_source", "algorithm.actor_rate_l1=true"], "^algorithm.actor_rate_l1: "),
        (["+experiment=pf_source", "budget.num_envs=0"], "budget.num_envs"),
        (["+experiment=pf_source", "env.random_speed=[1.5,0.5]"], "env.random_speed"),
        (["+experiment=pf_source", "env.random_path_length=[0,50]"], "env.random_path_length"),
        (["+experiment=pf_source", "env.random_start_delay=[5,1]"], "^env.random_start_delay"),
        (["+experiment=pf_source", "env.random_start_delay=[-1,1]"], "^env.random_start_delay"),
        (["+experiment=pf_source", "env.random_disturbance_scale=[2,1]"], "^env.random_disturb"),
        (["+experiment=pf_source", "env.random_disturbance_scale=[-1,1]"], "^env.random_disturb"),
        (["+experiment=formation", "env.heading_hold_speed=0"], "^env.heading_hold_speed"),
        (
            ["+experiment=formation", "eval_formation.heading_hold_speed=-1"],
            "^eval_formation.heading_hold_speed",
        ),
        (
            ["+experiment=pf_target", "curriculum.stages.1.init_from=nowhere"],
            "curriculum.stages[1].init_from",
        ),
        (
            ["+experiment=pf_target", "curriculum.stages.0.select=worst"],
            "curriculum.stages[0].select",
        ),
        (
            ["+experiment=formation", "curriculum.stages.2.select=best_converged"],
            "^curriculum.stages[2].select: best_converged judges path following",
        ),
        (
            ["+experiment=formation", "curriculum.stages.2.select=best_smooth"],
            "^curriculum.stages[2].select: best_smooth judges path following",
        ),
        (["+experiment=pf_source", "budget.validation_episodes=0"], "budget.validation_episodes"),
        (
            ["+experiment=pf_source", "budget.validation_min_converged=1.5"],
            "^budget.validation_min_converged: is a fraction",
        ),
        (
            ["+experiment=pf_source", "budget.validation_max_median_rmse=0"],
            "^budget.validation_max_median_rmse: must be > 0",
        ),
        (["+experiment=pf_source", "algorithm.hidden=[]"], "algorithm.hidden"),
        (["+experiment=pf_source", "algorithm.hidden=[64,0]"], "algorithm.hidden"),
        (["+experiment=pf_source", "algorithm.name=sac"], "algorithm.name"),
        (
            ["+experiment=pf_source", "algorithm=td3", "algorithm.policy_delay=0"],
            "algorithm.policy_delay",
        ),
        (["+experiment=pf_source", "algorithm.prior=los"], "^algorithm.prior: must be null"),
        (["+experiment=pf_source", "algorithm.prior_pull=1"], "^algorithm.prior_pull: pulls "),
        (["+experiment=pf_source", "algorithm.prior_pull=-1"], "^algorithm.prior_pull: must be"),
        (
            ["+experiment=pf_source", "algorithm.prior=clos", "algorithm.prior_pull_width=0"],
            "^algorithm.prior_pull_width: must be > 0",
        ),
        (
            ["+experiment=pf_source", "algorithm=td3", "algorithm.critic_previous_action=true"],
            "^algorithm.critic_previous_action: needs algorithm=ddpg",
        ),
        (
            ["+experiment=pf_source", "algorithm.prior=clos", "algorithm.prior_frames=-1"],
            "^algorithm.prior_frames",
        ),
        (["+experiment=pf_source", "device=cuda:7"], "device"),
        # one key: in training sim.device follows device
        (["+experiment=pf_source", "sim.device=cuda"], "^sim.device: follows device"),
        ([], "curriculum.stages"),
        # a stage's own training distribution (conf/experiment/route.yaml)
        (
            ["+experiment=route", "+curriculum.stages.2.env.speed=3"],
            r"^curriculum.stages\[2\].env.speed: is not a key of env",
        ),
        (
            ["+experiment=route", "curriculum.stages.2.env.random_route.legs=[0,3]"],
            r"^curriculum.stages\[2\].env.random_route.legs must be",
        ),
        (
            ["+experiment=route", "+curriculum.stages.2.env.acceptance_radius=10"],
            r"^curriculum.stages\[2\].env.acceptance_radius: 10.0 m is larger than half",
        ),
        (
            # 10 m slots on 40 m legs: turns of 150 deg would cut the inner follower's legs away
            ["+experiment=route", "curriculum.stages.4.env.random_route.max_turn_deg=150"],
            r"^curriculum.stages\[4\].env.random_route: with followers 10 m off the route",
        ),
        (
            ["+experiment=pf_source", "env.acceptance_radius=0"],
            "^env.acceptance_radius: must be > 0",
        ),
    ],
)
def test_bad_training_config_names_the_key(overrides, key):
    if "\\[" not in key:
        key = key.replace("[", r"\[").replace("]", r"\]")
    with pytest.raises(ConfigError, match=key):
        validate_train(train_cfg(*overrides))


def test_experiments_compose_as_curricula():
    c = train_cfg("+experiment=pf_target")
    names = [s.name for s in c.curriculum.stages]
    assert names == ["pf_source", "pf_target"]
    assert c.curriculum.stages[1].init_from == "pf_source"
    assert (c.curriculum.stages[1].reward.lambda_y, c.curriculum.stages[1].reward.c) == (1.5, 0.02)
    validate_train(c)


def test_stage_hash_covers_validation_only_when_it_selects():
    from usv_marl.train import stage_key

    def key(*ov):
        c = train_cfg("+experiment=pf_source", *ov)
        return stage_key(c, c.curriculum.stages[0], None)

    last = key()
    # select: last runs no validation: its keys cannot change the stage (and old caches stay valid)
    assert key("budget.validation_episodes=8") == last and key("budget.validation_seed=7") == last
    assert key("budget.validation_min_converged=0.5", "budget.validation_max_median_rmse=1") == last
    best = key("curriculum.stages.0.select=best")
    assert (
        best != last and key("curriculum.stages.0.select=best", "budget.validation_seed=7") != best
    )
    smooth = key("curriculum.stages.0.select=best_smooth")
    assert smooth not in (last, best)
    assert (
        key("curriculum.stages.0.select=best_smooth", "budget.validation_min_converged=0.5")
        != smooth
    )


def test_a_stage_trains_on_its_own_env_and_its_key_says_so():
    from usv_marl.episodes import make_train_env, with_stage
    from usv_marl.train import stage_key

    route, plain = train_cfg("+experiment=route"), train_cfg("+experiment=formation")
    validate_train(route)
    keys = lambda c: [stage_key(c, st, None) for st in c.curriculum.stages]
    # the letter's PF stages are the same stages (their caches are shared)
    assert keys(route)[:2] == keys(plain)[:2]
    other = train_cfg("+experiment=route", "curriculum.stages.2.env.random_route.legs=[2,3]")
    assert keys(other)[2] != keys(route)[2] and keys(other)[:2] == keys(route)[:2]
    st = route.curriculum.stages[2]
    assert route.env.random_route is None  # the stage's env, not everyone's
    env = make_train_env(with_stage(route, st), st.task, st.reward, 0, num_envs=8)
    env.reset()
    wp, last = env.task.scen.waypoints[:, 0], env.task.scen.last_leg[:, 0]
    legs = (wp[:, 1:] - wp[:, :-1]).norm(dim=-1)
    assert env.task.cfg.routed and int(last.min()) >= 1 and int(last.max()) <= 3
    assert all(
        15.0 - 1e-4 <= float(x) <= 35.0 + 1e-4
        for b in range(8)
        for x in legs[b, : int(last[b]) + 1]
    )
    f = route.curriculum.stages[4]
    fenv = make_train_env(with_stage(route, f), f.task, f.reward, 0, num_envs=2)
    assert fenv.task.cfg.max_steps == 1200 and fenv.task.cfg.routed


def test_the_prior_enters_the_stage_key_only_when_it_is_on():
    from usv_marl.train import stage_key

    def key(*ov):
        c = train_cfg("+experiment=pf_source", *ov)
        return stage_key(c, c.curriculum.stages[0], None)

    off = key()
    # off, its keys do not touch the stage (stages trained before the option keep their key)
    assert key("algorithm.prior_frames=5000") == off
    on = key("algorithm.prior=clos")
    assert on != off and key("algorithm.prior=clos", "algorithm.prior_frames=5000") != on


def test_checkpoint_errors_name_the_file(tmp_path):
    with pytest.raises(CheckpointError, match="does not exist.*make pretrained"):
        safe_load(tmp_path / "nope.pt", "make pretrained")
    bad = tmp_path / "trunc.pt"
    atomic_save({"format": 1, "kind": "actor", "x": torch.zeros(1000)}, bad)
    bad.write_bytes(bad.read_bytes()[:200])  # truncate it
    with pytest.raises(CheckpointError, match="trunc.pt is unreadable"):
        safe_load(bad)
    evil = tmp_path / "evil.pt"
    torch.save({"format": 1, "obj": Path("x")}, evil)  # not weights-only: refused
    with pytest.raises(CheckpointError, match="unreadable"):
        safe_load(evil)


def test_actor_checkpoint_task_and_shape_mismatch(tmp_path):
    from usv_marl.agents.actor_critic import ActorCriticAgent
    from usv_marl.agents.checkpoint import actor_payload
    from usv_marl.config import AlgorithmConfig

    cfg = AlgorithmConfig(hidden=[32, 32])
    ag = ActorCriticAgent(cfg, 6, [-0.5], [0.5], cfg.pf_obs_scale)
    p = atomic_save(actor_payload(ag, "path_following", 6, cfg.pf_obs_scale), tmp_path / "a.pt")
    _actor, _ck = load_actor(p, "path_following", 6)
    assert torch.load(p, weights_only=True)["obs_dim"] == 6
    with pytest.raises(CheckpointError, match="for task 'path_following', not 'formation'"):
        load_actor(p, "formation", 2)
    with pytest.raises(CheckpointError, match="observations of size 6, this task gives 4"):
        load_actor(p, "path_following", 4)


# A short pf_source run that must learn: 64 parallel episodes, 1000 batched steps, 7500 DDPG
# updates of batch 256 (about a minute here). What it checks is learning, not rounding: it is
# run for two seeds, one on one thread and one on two (the thread count changes the order of
# float sums), and each must halve the untrained actor's error and beat LOS on paper_pf. The
# same configuration was measured over seeds 0-4 before it was adopted (experiments/results/LOG.md).
SHORT = [
    "+experiment=pf_source",
    "budget.num_envs=64",
    "budget.pf_frames=64000",
    "budget.init_random_frames=4000",
    "budget.updates_per_step=8",
    "algorithm.batch_size=256",
    "algorithm.annealing_frames=64000",
    "live_eval.points=1",
    "live_eval.gif=false",
    "budget.checkpoint_every_frames=32000",
    "progress=false",
]
# LOS on paper_pf (Table 1, tests/test_clos.py checks it is above 0.5)
LOS_PAPER_PF_RMSE_25S = 0.818


def _short_run(tmp_path_factory, seed, threads, *extra):
    d = tmp_path_factory.mktemp(f"train_s{seed}")
    cfg = train_cfg(*SHORT, f"seed={seed}", f"threads={threads}", f"runs_dir={d}/runs", *extra)
    from usv_marl.agents.actor_critic import ActorCriticAgent
    from usv_marl.live_eval import PFLiveEval
    from usv_marl.train import run_curriculum

    previous = torch.get_num_threads()
    try:
        torch.manual_seed(cfg.seed)
        untrained = ActorCriticAgent(cfg.algorithm, 6, [-0.5], [0.5], cfg.algorithm.pf_obs_scale)
        before = PFLiveEval(cfg)(untrained.actor)
        summary = run_curriculum(cfg, d / "out")  # sets torch's threads to cfg.threads
    finally:
        torch.set_num_threads(previous)
    return cfg, d, before, summary


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    """Seed 0 on two threads, with select: best validating every 16000 frames."""
    return _short_run(
        tmp_path_factory,
        0,
        2,
        "curriculum.stages.0.select=best",
        "budget.validation_every_frames=16000",
        "budget.validation_episodes=16",
    )


@pytest.fixture(scope="module")
def short_run_one_thread(tmp_path_factory):
    return _short_run(tmp_path_factory, 1, 1)


@pytest.mark.parametrize(
    "run",
    [
        pytest.param(r, marks=pytest.mark.xdist_group(f"test_train.{r}"))
        for r in ("short_run", "short_run_one_thread")
    ],
)
def test_short_training_run_learns(run, request):
    _cfg, _d, before, summary = request.getfixturevalue(run)
    after = summary["stages"][0]["metrics"]
    # the untrained actor drifts off (RMSE after 25 s of metres); a minute of learning must at
    # least halve it, end below LOS, and raise the letter's target reward (measured: 0.12-0.70 m
    # over seeds 0-4 and both thread counts, experiments/results/LOG.md)
    assert after["cross_track_rmse_after_25s"] < 0.5 * before["cross_track_rmse_after_25s"], (
        before,
        after,
    )
    assert after["cross_track_rmse_after_25s"] < LOS_PAPER_PF_RMSE_25S, after
    assert after["mean_reward_target"] > before["mean_reward_target"]


def test_select_best_hands_on_the_best_validated_policy(short_run):
    """With select: best the stage scores its actor on held-out episodes every 4000 frames
    and exports (and would transfer) the best one, not the last."""
    from usv_marl.live_eval import validate_actor

    cfg, _d, _, summary = short_run
    st, stage = summary["stages"][0], cfg.curriculum.stages[0]
    m = st["metrics"]
    vals = m["validations"]
    assert [v["frames"] for v in vals] == [16000, 32000, 48000, 64000]
    best = max(vals, key=lambda v: v["return"])
    assert m["selected_frames"] == best["frames"] and m["validation_selected"] == best
    # the exported actor is that policy: validating it again gives the same return
    actor, _ = load_actor(st["actor"], "path_following", 6)
    again = validate_actor(cfg, stage, actor)
    assert again["return"] == pytest.approx(best["return"], rel=1e-6)
    # and the stage checkpoint, from which a transferred stage starts, holds the same actor
    from usv_marl.agents.actor_critic import ActorCriticAgent

    ag = ActorCriticAgent(cfg.algorithm, 6, [-0.5], [0.5], cfg.algorithm.pf_obs_scale)
    ag.loss.load_state_dict(torch.load(st["checkpoint"], weights_only=True)["agent"]["loss"])
    exported = torch.load(st["actor"], weights_only=True)["actor"]
    assert all(torch.equal(v, exported[k]) for k, v in ag.actor.state_dict().items())


def test_select_best_exports_an_earlier_policy_when_it_validates_best(tmp_path, monkeypatch):
    """The hand-on path where the best policy is not the last: validation is stubbed to rank
    the first of three validations best, and the exported actor must be that snapshot."""
    import usv_marl.stage_loop as tr
    from usv_marl.train import run_curriculum

    seen = []

    def fake_validate(cfg, stage, actor, pf_actor=None):
        seen.append({k: v.clone() for k, v in actor.state_dict().items()})
        return {"return": -float(len(seen))}  # 1st best, then worse

    monkeypatch.setattr(tr, "validate_actor", fake_validate)
    cfg = train_cfg(
        "+experiment=pf_source",
        "curriculum.stages.0.select=best",
        "budget.pf_frames=1200",
        "budget.num_envs=4",
        "budget.init_random_frames=200",
        "budget.updates_per_step=2",
        "live_eval.points=1",
        "live_eval.gif=false",
        "budget.validation_every_frames=400",
        "algorithm.hidden=[32,32]",
        "scenario.duration=10",
        f"runs_dir={tmp_path}/runs",
        "progress=false",
    )
    st = run_curriculum(cfg, tmp_path / "out")["stages"][0]
    assert len(seen) == 3 and st["metrics"]["selected_frames"] == 400
    assert any(not torch.equal(seen[0][k], seen[-1][k]) for k in seen[0])  # the policy did change
    exported = torch.load(st["actor"], weights_only=True)
    assert exported["frames"] == 400
    assert all(torch.equal(v, seen[0][k]) for k, v in exported["actor"].items())


def test_best_converged_ranks_by_the_count_then_the_median():
    from usv_marl.stage_loop import LoopState

    loop = LoopState()
    loop.validations = [
        {"frames": 1, "score": [20, -0.30]},
        {"frames": 2, "score": [25, -0.40]},
        {"frames": 3, "score": [25, -0.35]},
        {"frames": 4, "score": [25, -0.35]},  # a tie keeps the earlier policy
    ]
    assert loop.best_validation()["frames"] == 3
    # validations saved before scores existed rank by their return
    loop.validations = [{"frames": 1, "return": 3.0}, {"frames": 2, "return": 5.0}]
    assert loop.best_validation()["frames"] == 2


def test_best_smooth_ranks_passing_policies_by_total_variation():
    """select: best_smooth: a validation that meets the bar (30 of 32 converge, median <= 0.2 m)
    beats every one that does not, the smoother of two passing ones wins, and those that miss
    the bar rank as under best_converged."""
    from types import SimpleNamespace

    from usv_marl.live_eval import convergence_score
    from usv_marl.stage_loop import LoopState

    bar = SimpleNamespace(validation_min_converged=0.9375, validation_max_median_rmse=0.2)
    score = lambda n, med, tv: convergence_score(n, med, tv, 32, bar)
    assert convergence_score(30, 0.1, 2.0, 32) == [30, -0.1]  # no bar: best_converged's score
    loop = LoopState()
    loop.validations = [
        {"frames": 1, "score": score(32, 0.05, 9.0)},  # the most converged, but rough
        {"frames": 2, "score": score(31, 0.15, 2.5)},
        {"frames": 3, "score": score(30, 0.19, 1.9)},  # the smoothest that passes
        {"frames": 4, "score": score(29, 0.10, 0.5)},  # smoother, but misses the count
        {"frames": 5, "score": score(32, 0.21, 0.5)},  # ... or the median
        {"frames": 6, "score": score(30, 0.19, 1.9)},  # a tie keeps the earlier policy
    ]
    assert loop.best_validation()["frames"] == 3
    loop.validations = [v for v in loop.validations if v["frames"] in (4, 5)]
    assert loop.best_validation()["frames"] == 5  # none passes: the count, then the median


@pytest.mark.parametrize("select", ["best_converged", "best_smooth"])
def test_convergence_selection_validates_on_held_out_episodes_only(select):
    """The score of select: best_converged and best_smooth comes from the held-out episodes of
    budget.validation_seed, never from the evaluation scenario (row 0 of the batch)."""
    from usv_marl.agents.actor_critic import ActorCriticAgent
    from usv_marl.live_eval import convergence_score, validate_actor

    def score(*ov):
        c = train_cfg(
            "+experiment=pf_source",
            f"curriculum.stages.0.select={select}",
            "budget.validation_episodes=4",
            "scenario.duration=45",
            *ov,
        )
        validate_train(c)
        torch.manual_seed(0)
        ag = ActorCriticAgent(c.algorithm, 6, [-0.5], [0.5], c.algorithm.pf_obs_scale)
        return validate_actor(c, c.curriculum.stages[0], ag.actor), c.budget

    v, budget = score()
    assert set(v) == {
        "converged",
        "rmse_after_25s_median",
        "command_total_variation_median",
        "score",
    }
    n, med, tv = v["converged"], v["rmse_after_25s_median"], v["command_total_variation_median"]
    assert 0 <= n <= 4 and tv > 0
    bar = budget if select == "best_smooth" else None
    assert v["score"] == convergence_score(n, med, tv, 4, bar)
    assert score("scenario.initial_pose=[0,-30,45]")[0] == v  # the scenario plays no part
    assert score("budget.validation_seed=5")[0] != v  # the episodes do


def test_stage_artifacts_and_cache(short_run, capsys):
    cfg, d, _, summary = short_run
    st = summary["stages"][0]
    ck = torch.load(st["checkpoint"], weights_only=True)  # a stage checkpoint never executes code
    assert ck["counters"]["frames"] == 64000 and ck["kind"] == "stage" and ck["algorithm"] == "ddpg"
    # its TensorBoard run (tests/test_dashboard.py)
    run = Path((Path(st["dir"]) / "tensorboard_run.txt").read_text())
    assert (
        run.parts[-4:-2] == ("pf_source", "ddpg")
        and run.name == "pf_source"
        and any(run.glob("events.*"))
    )
    load_actor(st["actor"], "path_following", 6)
    from usv_marl.train import run_curriculum

    again = run_curriculum(cfg, d / "out2")  # same stage config: skipped
    assert again["stages"][0]["skipped"] and again["stages"][0]["checkpoint"] == st["checkpoint"]


def test_train_cli_bad_value_is_one_line(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "usv_marl.train",
            "+experiment=pf_source",
            "budget.tau=-1",
            f"hydra.run.dir={tmp_path}",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env=env,
    )
    assert p.returncode == 2 and "Traceback" not in p.stderr
    assert "budget.tau" in p.stderr and len(p.stderr.strip().splitlines()) == 1


def _agent_pair(cfg_a, cfg_b):
    """Two DDPG agents with the same networks and targets."""
    from usv_marl.agents.actor_critic import ActorCriticAgent

    a = ActorCriticAgent(cfg_a, 6, [-0.5], [0.5], cfg_a.pf_obs_scale)
    b = ActorCriticAgent(cfg_b, 6, [-0.5], [0.5], cfg_b.pf_obs_scale)
    b.loss.load_state_dict(a.loss.state_dict())
    return a, b


def test_soft_update_matches_torchrl_after_a_load():
    """ForeachSoftUpdate moves the loss's own target tensors exactly as TorchRL's SoftUpdate,
    also after load_state_dict (a transferred stage loads its source's networks after the
    updater was built)."""
    from dataclasses import replace

    from torchrl.objectives import SoftUpdate

    from usv_marl.config import AlgorithmConfig

    cfg = replace(AlgorithmConfig(), tau=0.1)
    torch.manual_seed(0)
    ours, ref = _agent_pair(cfg, cfg)
    reference = SoftUpdate(ref.loss, tau=0.1)  # its init_ copies sources onto targets, as ours did
    donor, _ = _agent_pair(cfg, cfg)  # other sources and targets, loaded into both afterwards
    with torch.no_grad():  # sources away from their targets, in both networks
        donor.loss.actor_network_params.apply_(lambda p: p.add_(1.0))
        donor.loss.value_network_params.apply_(lambda p: p.sub_(0.5))
    for ag in (ours, ref):
        ag.loss.load_state_dict(donor.loss.state_dict())
    for net in ("actor", "value"):
        t0 = getattr(ours.loss, f"target_{net}_network_params").flatten_keys().clone()
        for _ in range(3):
            ours.target.step()
            reference.step()
        mine = getattr(ours.loss, f"target_{net}_network_params").flatten_keys()
        theirs = getattr(ref.loss, f"target_{net}_network_params").flatten_keys()
        moved = [k for k in mine.keys() if not torch.equal(mine[k], t0[k])]
        assert len(moved) == 6, f"{net}: the targets of 3 weights and 3 biases move, not {moved}"
        for k in mine.keys():
            assert torch.equal(mine[k], theirs[k]), (net, k)


def test_fused_adam_takes_the_same_steps():
    from dataclasses import replace

    from tensordict import TensorDict

    from usv_marl.config import AlgorithmConfig

    torch.manual_seed(1)
    cfg = replace(AlgorithmConfig(), weight_decay=0.01)
    # the default: the unfused Adam the shipped policies were trained with
    assert not cfg.fused_adam
    f, u = _agent_pair(replace(cfg, fused_adam=True), cfg)
    assert f.opt_critic.defaults["fused"] and not u.opt_critic.defaults["fused"]
    B = 64
    batch = TensorDict(
        {
            "observation": torch.randn(B, 6),
            "action": torch.rand(B, 1) - 0.5,
            "next": {
                "observation": torch.randn(B, 6),
                "reward": torch.randn(B, 1),
                "done": torch.zeros(B, 1, dtype=torch.bool),
                "terminated": torch.zeros(B, 1, dtype=torch.bool),
            },
        },
        [B],
    )
    before = {
        n: getattr(f.loss, f"{n}_network_params").flatten_keys().clone() for n in ("actor", "value")
    }
    for ag in (f, u):
        for _ in range(3):
            ag.update(batch)
    for n, b0 in before.items():  # the change of every parameter agrees to rounding
        x = getattr(f.loss, f"{n}_network_params").flatten_keys()
        y = getattr(u.loss, f"{n}_network_params").flatten_keys()
        for k in x.keys():
            dx, dy = x[k] - b0[k], y[k] - b0[k]
            if "weight" in k or "bias" in k:
                assert dx.abs().max() > 0, (n, k)
            torch.testing.assert_close(dx, dy, rtol=1e-3, atol=1e-7)
    f.load_state_dict(u.state_dict())  # an unfused run's optimiser state keeps this config's kernel
    assert all(g["fused"] for o in (f.opt_actor, f.opt_critic) for g in o.param_groups)


def test_foreach_adam_takes_bit_for_bit_the_steps_of_the_loop_adam():
    """The agent's Adam runs PyTorch's multi-tensor implementation (faster on CPU, where PyTorch
    defaults to a loop over tensors) and moves every parameter exactly as the loop does, so the
    shipped policies, trained before the switch, are reproduced bit for bit."""
    from dataclasses import replace

    from tensordict import TensorDict

    from usv_marl.config import AlgorithmConfig

    torch.manual_seed(2)
    cfg = replace(AlgorithmConfig(), weight_decay=0.01)
    fe, loop = _agent_pair(cfg, cfg)
    assert all(o.defaults["foreach"] for o in (fe.opt_actor, fe.opt_critic))
    for o in (loop.opt_actor, loop.opt_critic):
        for g in o.param_groups:
            g["foreach"] = False
    B = 64
    batch = TensorDict(
        {
            "observation": torch.randn(B, 6),
            "action": torch.rand(B, 1) - 0.5,
            "next": {
                "observation": torch.randn(B, 6),
                "reward": torch.randn(B, 1),
                "done": torch.zeros(B, 1, dtype=torch.bool),
                "terminated": torch.zeros(B, 1, dtype=torch.bool),
            },
        },
        [B],
    )
    before = fe.loss.actor_network_params.flatten_keys().clone()
    for ag in (fe, loop):
        for _ in range(3):
            ag.update(batch)
    for n in ("actor", "value", "target_actor", "target_value"):
        x = getattr(fe.loss, f"{n}_network_params").flatten_keys()
        y = getattr(loop.loss, f"{n}_network_params").flatten_keys()
        assert all(torch.equal(x[k], y[k]) for k in x.keys()), n
    moved = fe.loss.actor_network_params.flatten_keys()
    weights = [k for k in moved.keys() if k.endswith(("weight", "bias"))]
    # the steps moved them
    assert len(weights) == 6 and all(not torch.equal(moved[k], before[k]) for k in weights)
    # a checkpoint saved with the loop: this config's kernel flags stay
    fe.load_state_dict(loop.state_dict())
    assert all(g["foreach"] is True for o in (fe.opt_actor, fe.opt_critic) for g in o.param_groups)


def _batch(B=64):
    from tensordict import TensorDict

    return TensorDict(
        {
            "observation": torch.randn(B, 6),
            "action": torch.rand(B, 1) - 0.5,
            "next": {
                "observation": torch.randn(B, 6),
                "reward": torch.randn(B, 1),
                "done": torch.zeros(B, 1, dtype=torch.bool),
                "terminated": torch.zeros(B, 1, dtype=torch.bool),
            },
        },
        [B],
    )


def test_td3_has_twin_critics_and_delays_the_actor_and_the_targets():
    from dataclasses import replace

    from torchrl.objectives import TD3Loss

    from usv_marl.agents.actor_critic import ActorCriticAgent
    from usv_marl.config import AlgorithmConfig

    torch.manual_seed(3)
    cfg = replace(AlgorithmConfig(), name="td3", policy_delay=2, hidden=[32, 32])
    ag = ActorCriticAgent(cfg, 6, [-0.5], [0.5], cfg.pf_obs_scale)
    assert isinstance(ag.loss, TD3Loss) and ag.loss.num_qvalue_nets == 2
    critics = ag.loss.qvalue_network_params.flatten_keys()
    w = next(k for k in critics.keys() if k.endswith("weight"))
    # two different critics
    assert critics[w].shape[0] == 2 and not torch.equal(critics[w][0], critics[w][1])
    snap = lambda name: getattr(ag.loss, name).flatten_keys().clone()
    b = _batch()
    actor0, target0, critic0 = (
        snap("actor_network_params"),
        snap("target_actor_network_params"),
        snap("qvalue_network_params"),
    )
    out = ag.update(b)  # critic step 1: the critics move, the actor and every target stay
    assert set(out) == {"loss_actor", "loss_critic", "q_value"}
    assert any(not torch.equal(v, critic0[k]) for k, v in snap("qvalue_network_params").items())
    assert all(torch.equal(v, actor0[k]) for k, v in snap("actor_network_params").items())
    assert all(torch.equal(v, target0[k]) for k, v in snap("target_actor_network_params").items())
    ag.update(b)  # critic step 2: now the actor and the targets move too
    assert any(not torch.equal(v, actor0[k]) for k, v in snap("actor_network_params").items())
    assert any(
        not torch.equal(v, target0[k]) for k, v in snap("target_actor_network_params").items()
    )
    # the counter of critic steps is part of the agent's state (a resumed run keeps the phase)
    other = ActorCriticAgent(cfg, 6, [-0.5], [0.5], cfg.pf_obs_scale)
    other.load_state_dict(ag.state_dict())
    assert other.critic_steps == 2


def test_an_actor_of_any_algorithm_is_a_pfacn_and_stages_do_not_mix_critics(tmp_path, capsys):
    from dataclasses import replace

    from usv_marl.agents.actor_critic import ActorCriticAgent
    from usv_marl.agents.actor_guidance import load_pf_guidance
    from usv_marl.agents.checkpoint import actor_payload
    from usv_marl.config import AlgorithmConfig

    cfg = replace(AlgorithmConfig(), name="td3", policy_delay=2, hidden=[16, 16])
    ag = ActorCriticAgent(cfg, 6, [-0.5], [0.5], cfg.pf_obs_scale)
    p = atomic_save(
        actor_payload(ag, "path_following", 6, cfg.pf_obs_scale), tmp_path / "td3_actor.pt"
    )
    assert torch.load(p, weights_only=True)["algorithm"] == "td3"
    g = load_pf_guidance(str(p))
    obs = torch.randn(5, 6)
    from tensordict import TensorDict

    want = ag.actor(TensorDict({"observation": obs}, [5]))["action"]
    assert torch.equal(g.actor(TensorDict({"observation": obs}, [5]))["action"], want)
    # a DDPG stage given as init_from to a TD3 stage: one line saying what does not transfer
    from usv_marl.train import run_curriculum

    tiny = [
        "budget.pf_frames=400",
        "budget.num_envs=4",
        "budget.init_random_frames=200",
        "budget.updates_per_step=1",
        "live_eval.points=1",
        "live_eval.gif=false",
        "algorithm.hidden=[16,16]",
        "scenario.duration=5",
        "progress=false",
        f"runs_dir={tmp_path}/runs",
    ]
    src = run_curriculum(train_cfg("+experiment=pf_source", *tiny), tmp_path / "a")["stages"][0][
        "checkpoint"
    ]
    cfg2 = train_cfg(
        "+experiment=pf_source", *tiny, "algorithm=td3", f"curriculum.stages.0.init_from={src}"
    )
    with pytest.raises(
        CheckpointError,
        match="is a ddpg stage and this stage runs td3: its critic does not transfer",
    ):
        run_curriculum(cfg2, tmp_path / "b")
    # nor to a stage whose critic also reads the previous command
    cfg3 = train_cfg(
        "+experiment=pf_source",
        *tiny,
        "algorithm.critic_previous_action=true",
        f"curriculum.stages.0.init_from={src}",
    )
    with pytest.raises(CheckpointError, match="critic reads no input beyond observation"):
        run_curriculum(cfg3, tmp_path / "c")


def test_episode_bookkeeping_sums_the_reward_parts_the_env_reports():
    # the training loop logs the env's own reward parts: they add up to the episode return
    from usv_marl.envs import UsvFleetEnv
    from usv_marl.rewards import PF_REWARD_PARTS
    from usv_marl.stage_loop import LoopState, episode_bookkeeping

    E, g = 4, "leader"
    env = UsvFleetEnv(num_envs=E, num_followers=0, lambda_x=0.5, lambda_y=1.5, c=0.02, seed=3)
    gen = torch.Generator().manual_seed(0)
    loop = LoopState(ep_ret=torch.zeros(E), ep_parts=torch.zeros(E, len(PF_REWARD_PARTS)))
    td = env.reset()
    for _ in range(40):
        td[g, "action"] = 0.5 * (2 * torch.rand(E, 1, 1, generator=gen) - 1)
        td, nxt = env.step_and_maybe_reset(td)
        episode_bookkeeping(loop, td, g, "path_following", None, 0)
        td = nxt
    assert torch.allclose(loop.ep_parts.sum(-1), loop.ep_ret, atol=1e-4)
    assert (loop.ep_parts[:, 3] < 0).all()  # the rate penalty of random commands


def _agents(cfg, seed=5):
    from dataclasses import replace

    from usv_marl.agents.actor_critic import ActorCriticAgent

    out = []
    for compile_ in (False, True):
        torch.manual_seed(seed)
        out.append(
            ActorCriticAgent(replace(cfg, compile=compile_), 6, [-0.5], [0.5], cfg.pf_obs_scale)
        )
    return out


def _assert_same_networks(agents):
    eager, other = agents
    for k in ("actor_network_params", "target_actor_network_params", eager.algorithm.critic_params):
        a, b = (getattr(ag.loss, k).flatten_keys() for ag in agents)
        for key in a.keys():
            torch.testing.assert_close(a[key], b[key], rtol=1e-4, atol=1e-5)
    for oa, ob in ((eager.opt_actor, other.opt_actor), (eager.opt_critic, other.opt_critic)):
        for sa, sb in zip(oa.state.values(), ob.state.values()):
            torch.testing.assert_close(sa["step"], sb["step"])
            torch.testing.assert_close(sa["exp_avg_sq"], sb["exp_avg_sq"], rtol=1e-3, atol=1e-9)


@pytest.mark.slow
def test_the_compiled_update_takes_the_eager_steps():
    """algorithm.compile=true traces the whole update (TorchRL loss, backward, both Adam steps,
    the soft target update) once per kind of update and runs it as one Inductor graph. TD3
    runs both of its graphs, the critic-only update and the one with the actor step; its
    target smoothing noise is zero here, so that eager and compiled draw nothing that differs.
    After the same updates from the same weights, every network, target and Adam state equals
    the eager agent's to float tolerance: the graph reads and writes the agent's own tensors."""
    from dataclasses import replace

    from usv_marl.config import AlgorithmConfig

    cfg = replace(AlgorithmConfig(), name="td3", policy_delay=2, hidden=[32, 32], target_noise=0.0)
    agents = _agents(cfg)
    torch.manual_seed(6)
    batches = [_batch() for _ in range(6)]
    for ag in agents:
        outs = [ag.update(b) for b in batches]
    comp = agents[1]
    assert agents[0]._traced is None and not comp._traced.fell_back
    assert comp._traced.traces == 2  # the critic-only graph and the actor-step graph
    _assert_same_networks(agents)
    assert all(torch.isfinite(v).all() for v in outs[-1].values())
    # a load replaces Adam's state tensors: the graphs then update the new ones
    sd = copy.deepcopy(agents[0].state_dict())
    for ag in agents:
        ag.load_state_dict(copy.deepcopy(sd))
        for b in batches[:2]:
            ag.update(b)
    _assert_same_networks(agents)
    assert comp._traced.traces == 2


@pytest.mark.slow
@pytest.mark.parametrize("where", ["compile", "trace"])
def test_a_compile_that_fails_steps_once(monkeypatch, caplog, where):
    """The call that traces is the update itself. A compile that fails after the trace keeps
    that step (it is not repeated eagerly); a trace that fails half-way (here: after the whole
    step ran) puts the state back before the eager step. Either way one line names
    algorithm.compile, the agent runs eager from then on, and its networks and Adam states are
    the eager agent's."""
    from dataclasses import replace

    import torch._inductor
    import torch.fx.experimental.proxy_tensor as proxy_tensor

    from usv_marl.config import AlgorithmConfig

    def broken(*a, **k):
        raise RuntimeError("no C++ compiler")

    def trace_that_fails(fn, **kw):
        def run(*args):
            fn(*args)  # the whole step, for real
            raise RuntimeError("no C++ compiler")

        return run

    if where == "compile":
        monkeypatch.setattr(torch._inductor, "standalone_compile", broken)
    else:
        monkeypatch.setattr(proxy_tensor, "make_fx", trace_that_fails)
    agents = _agents(replace(AlgorithmConfig(), hidden=[16, 16]))
    torch.manual_seed(6)
    batches = [_batch() for _ in range(3)]
    with caplog.at_level("WARNING", logger="usv_marl"):
        for ag in agents:
            for b in batches:
                ag.update(b)
    assert agents[1]._traced.fell_back
    lines = [r.getMessage() for r in caplog.records if "algorithm.compile" in r.getMessage()]
    assert len(lines) == 1 and "no C++ compiler" in lines[0]
    _assert_same_networks(agents)


def test_the_actor_average_is_the_polyak_average_of_the_actor_steps():
    """With algorithm.actor_average_rate = r the average moves by r toward the actor after each
    actor step (TD3: every second update) and survives a state_dict round trip; off, the policy
    is the actor."""
    from dataclasses import replace

    from usv_marl.agents.actor_critic import ActorCriticAgent
    from usv_marl.config import AlgorithmConfig

    r = 0.3
    cfg = replace(AlgorithmConfig(name="td3", policy_delay=2), hidden=[16, 16], batch_size=8)
    torch.manual_seed(0)
    agent = ActorCriticAgent(replace(cfg, actor_average_rate=r), 6, [-0.5], [0.5])
    expected = [p.detach().clone() for p in agent.actor.parameters()]
    batch = _batch(8)
    for i in range(5):
        before = [p.detach().clone() for p in agent.actor.parameters()]
        agent.update(batch)
        actor_step = (i + 1) % 2 == 0
        now = list(agent.actor.parameters())
        assert any(not torch.equal(a, b) for a, b in zip(before, now)) == actor_step
        if actor_step:
            expected = [e + r * (p.detach() - e) for e, p in zip(expected, now)]
        for e, a in zip(expected, agent.average.parameters()):
            torch.testing.assert_close(a, e)
    assert agent.policy is agent.average and not any(
        torch.equal(a, p) for a, p in zip(agent.average.parameters(), agent.actor.parameters())
    )
    torch.manual_seed(1)
    again = ActorCriticAgent(replace(cfg, actor_average_rate=r), 6, [-0.5], [0.5])
    again.load_state_dict(agent.state_dict())
    pairs = zip(again.average.parameters(), agent.average.parameters())
    assert all(torch.equal(a, b) for a, b in pairs)
    off = ActorCriticAgent(cfg, 6, [-0.5], [0.5])
    assert off.average is None and off.policy is off.actor and "average" not in off.state_dict()


def test_a_stage_hands_on_the_actor_average(tmp_path):
    """With algorithm.actor_average_rate a stage exports the average as actor.pt and the online
    actor as actor_online.pt (with its live evaluation in metrics.json), and a transferred
    stage continues from the average: its actor and its average both start there."""
    from usv_marl.agents.actor_critic import ActorCriticAgent
    from usv_marl.train import run_curriculum

    nets = ("actor_network_params", "target_actor_network_params")
    cfg = train_cfg(
        "+experiment=pf_target",
        "budget.pf_frames=800",
        "budget.pf_transfer_frames=400",
        "budget.num_envs=4",
        "budget.init_random_frames=200",
        "budget.updates_per_step=2",
        "live_eval.points=1",
        "live_eval.gif=false",
        "algorithm.hidden=[32,32]",
        "algorithm.actor_average_rate=0.05",
        "scenario.duration=10",
        f"runs_dir={tmp_path}/runs",
        "progress=false",
    )
    source, target = run_curriculum(cfg, tmp_path / "out")["stages"]
    for st in (source, target):
        d = Path(st["actor"]).parent
        avg = torch.load(st["actor"], weights_only=True)["actor"]
        online = torch.load(d / "actor_online.pt", weights_only=True)["actor"]
        assert any(not torch.equal(v, online[k]) for k, v in avg.items())
        ck = safe_load(st["checkpoint"])
        assert all(torch.equal(v, ck["agent"]["average"][k]) for k, v in avg.items())
        # the stage's actor and target actor are the average (what a transfer starts from)
        ag = ActorCriticAgent(cfg.algorithm, 6, [-0.5], [0.5], cfg.algorithm.pf_obs_scale)
        ag.loss.load_state_dict(ck["agent"]["loss"])
        assert all(torch.equal(v, avg[k]) for k, v in ag.actor.state_dict().items())
        a, t = (getattr(ag.loss, n).flatten_keys() for n in nets)
        assert all(torch.equal(v, t[k]) for k, v in a.items())
        # the online actor's live evaluation, beside the average's
        online_eval = st["metrics"]["online_actor"]
        assert "cross_track_rmse" in online_eval and set(online_eval) <= set(st["metrics"])
    # the target stage's average started at the source's average: after 400 frames it is still
    # closer to it than the target stage's online actor is
    src = torch.load(source["actor"], weights_only=True)["actor"]
    d = Path(target["actor"]).parent
    tgt_avg = torch.load(target["actor"], weights_only=True)["actor"]
    tgt_online = torch.load(d / "actor_online.pt", weights_only=True)["actor"]
    gap = lambda a: sum(float((a[k] - src[k]).pow(2).sum()) for k in src)
    assert 0 < gap(tgt_avg) < gap(tgt_online)


def test_ou_noise_restarts_where_an_episode_starts(tmp_path):
    """algorithm.noise=ou: the loop gives TorchRL's OU module the is_init flag (as InitTracker
    would), so its process restarts at every episode start, and it warns of nothing. Before the
    flag, the process of an env ran on across every reset in which all envs ended together."""
    import warnings

    from usv_marl.stage_loop import IS_INIT, StageRun

    c = train_cfg(
        "+experiment=pf_source",
        "algorithm.noise=ou",
        "budget.num_envs=3",
        "budget.n_step=1",
        "budget.init_random_frames=0",
        "env.max_steps=4",
        "live_eval.episodes=0",
        "progress=false",
    )
    validate_train(c)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)  # TorchRL's warning of a missing is_init
        run = StageRun.start(c, c.curriculum.stages[0], tmp_path, None, None, None)
        td, g, seen = run.td, run.group, []
        for _ in range(10):
            td, td_next = run.collect(td)
            seen.append(td[g, "_ou_steps"].reshape(-1).tolist())
            assert torch.equal(td_next[g, IS_INIT], td["next", g, "done"])
            td = td_next
    assert seen == [[k % 4 + 1] * 3 for k in range(10)]  # 1, 2, 3, 4, then 1 again

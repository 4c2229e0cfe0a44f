"""The course features of a path-following network (``algorithm.pf_features=course``,
``agents.actor_critic.CourseFeatures``): X_PF plus chi_e and chi_d, the two angles of
course-based LOS, computed inside the actor and the critic."""

import math
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from usv_marl.agents.actor_critic import (
    ActorCriticAgent,
    CourseFeatures,
    HeadingFreeCourseFeatures,
    make_actor,
)
from usv_marl.agents.checkpoint import CheckpointError, actor_payload, atomic_save, load_actor
from usv_marl.config import AlgorithmConfig, GuidanceConfig
from usv_marl.geometry import PF_OBSERVATION, PathErrors
from usv_marl.guidance import make_guidance


def _observations(n: int, seed: int, integral: bool = False) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    lo = torch.tensor([-math.pi, -0.5, -15.0, -1.5, -150.0, -1.6, -5.0][: 7 if integral else 6])
    hi = torch.tensor([math.pi, 0.5, 15.0, 1.5, 0.0, 1.6, 5.0][: 7 if integral else 6])
    return lo + (hi - lo) * torch.rand(n, lo.numel(), generator=g)


@pytest.mark.parametrize("integral", [False, True])
def test_the_features_are_the_angles_of_course_based_los(integral):
    obs = _observations(256, 0, integral)
    out = CourseFeatures()(obs)
    assert out.shape == (256, obs.shape[1] + 2)
    assert torch.equal(out[:, : obs.shape[1]], obs)  # X_PF (and y_int) pass unchanged
    col = PF_OBSERVATION.index
    y_e, y_e_dot, x_e_dot = obs[:, col("y_e")], obs[:, col("y_e_dot")], obs[:, col("x_e_dot")]
    chi_e, chi_d = out[:, -2], out[:, -1]
    # chi_e is the course over ground relative to the path: tan chi_e = y_e_dot / |x_e_dot|
    torch.testing.assert_close(torch.tan(chi_e) * x_e_dot.abs(), y_e_dot)
    assert bool((chi_e.abs() <= math.pi / 2).all())
    torch.testing.assert_close(torch.tan(-chi_d) * GuidanceConfig.delta, y_e)
    # CLOS is k_chi (chi_d - chi_e), saturated: the features carry the whole law
    e = PathErrors(**{k: obs[:, col(k)] for k in PathErrors._fields})
    clos = make_guidance(GuidanceConfig(name="clos"))
    r_d, _ = clos.step(None, e, None, None, None, 0.05)
    r_max = clos.heading.r_max
    assert torch.equal(r_d, (GuidanceConfig.k_chi * (chi_d - chi_e)).clamp(-r_max, r_max))


def test_both_networks_read_the_features_and_the_checkpoint_keeps_them(tmp_path):
    cfg = AlgorithmConfig(hidden=[16, 16])
    torch.manual_seed(0)
    on = ActorCriticAgent(cfg, 6, [-0.5], [0.5], cfg.pf_obs_scale, features="course")
    off = ActorCriticAgent(cfg, 6, [-0.5], [0.5], cfg.pf_obs_scale)
    # the first layers see 6 + 2 inputs (the critic one more, the action)
    first = lambda m: next(p for n, p in m.named_parameters() if n.endswith("weight"))
    assert first(on.actor).shape[1] == 8 and first(on.critic).shape[1] == 9
    assert first(off.actor).shape[1] == 6 and first(off.critic).shape[1] == 7
    obs = _observations(32, 1)
    td = TensorDict({"observation": obs}, batch_size=[32])
    want = on.actor(td.clone())["action"]
    p = atomic_save(actor_payload(on, "path_following", 6, cfg.pf_obs_scale), tmp_path / "a.pt")
    actor, ck = load_actor(p, "path_following", 6)
    assert ck["features"] == "course"
    assert torch.equal(actor(td.clone())["action"], want)
    # an actor without features writes the checkpoint format it always had
    assert "features" not in actor_payload(off, "path_following", 6, cfg.pf_obs_scale)
    bad = {**ck, "features": "polar"}
    q = atomic_save(bad, tmp_path / "b.pt")
    with pytest.raises(
        CheckpointError, match="has features 'polar', not one of course, course_heading_free$"
    ):
        load_actor(q, "path_following", 6)


def test_without_features_the_actor_is_the_one_before_the_option():
    """Off, the actor's layers, parameter names and initial weights are those of a plain
    ObsScale + MLP (so earlier checkpoints and seeds are unchanged)."""
    torch.manual_seed(3)
    a = make_actor(6, [-0.5], [0.5], (16, 16), [1.0] * 6)
    torch.manual_seed(3)
    b = make_actor(6, [-0.5], [0.5], (16, 16), [1.0] * 6, features=None)
    sa, sb = a.state_dict(), b.state_dict()
    assert list(sa) == list(sb) and all(torch.equal(sa[k], sb[k]) for k in sa)
    assert "module.0.module.0.scale" in sa  # ObsScale first, the MLP after it


def test_the_option_enters_the_path_following_keys_only_and_transfers_only_to_its_kind(tmp_path):
    from hydra import compose, initialize_config_dir

    from tests.conftest import CONF_DIR, formation_key_ignores, tiny_pf_target
    from usv_marl.config import ConfigError, validate_train
    from usv_marl.stage_loop import train_stage
    from usv_marl.train import run_curriculum, stage_key

    def cfg(*ov, experiment=()):
        with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
            return compose("train", overrides=[*tiny_pf_target(tmp_path, 100), *ov, *experiment])

    off, on = cfg(), cfg("algorithm.pf_features=course")
    for i, parent in ((0, None), (1, "parent")):
        k = lambda c, i=i, parent=parent: stage_key(c, c.curriculum.stages[i], parent)
        assert k(cfg("algorithm.pf_features=null")) == k(off) != k(on)
    # the FACN reads X_F: its stage follows its frozen PFACN's checkpoint, not this key
    assert formation_key_ignores("algorithm.pf_features=course")
    with pytest.raises(
        ConfigError, match="^algorithm.pf_features: must be null, 'course' or 'course_heading_free'"
    ):
        validate_train(cfg("algorithm.pf_features=polar"))

    previous = torch.get_num_threads()
    try:
        summary = run_curriculum(cfg(), tmp_path / "a")  # both stages without features
        source = summary["stages"][0]["checkpoint"]
        c = cfg("algorithm.pf_features=course")
        with pytest.raises(CheckpointError, match="read the features None, this stage's 'course'"):
            train_stage(c, c.curriculum.stages[1], tmp_path / "t", Path(source))
        with_features = run_curriculum(c, tmp_path / "b")
    finally:
        torch.set_num_threads(previous)
    for st in with_features["stages"]:
        assert torch.load(st["actor"], weights_only=True)["features"] == "course"


@pytest.mark.parametrize("integral", [False, True])
def test_the_heading_free_actor_reads_everything_but_psi_e_and_its_critic_reads_psi_e(
    integral, tmp_path
):
    """``course_heading_free``: the actor's features are CourseFeatures' less psi_e, so its
    action does not move with psi_e (the crab angle) and does with every other input; the
    critic keeps psi_e; the checkpoint rebuilds the same actor."""
    obs = _observations(64, 2, integral)
    d = obs.shape[1]
    out = HeadingFreeCourseFeatures()(obs)
    keep = [i for i in range(d + 2) if i != PF_OBSERVATION.index("psi_e")]
    assert torch.equal(out, CourseFeatures()(obs)[:, keep])
    cfg = AlgorithmConfig(hidden=[16, 16])
    scale = [*cfg.pf_obs_scale, *([cfg.pf_int_scale] if integral else [])]
    torch.manual_seed(0)
    agent = ActorCriticAgent(cfg, d, [-0.5], [0.5], scale, features="course_heading_free")
    first = lambda m: next(p for n, p in m.named_parameters() if n.endswith("weight"))
    assert first(agent.actor).shape[1] == d + 1 and first(agent.critic).shape[1] == d + 3
    # every kept column keeps its own scale (psi_e's, the first, is the one left out)
    actor_scale = agent.actor[0].module[0][1].scale
    assert actor_scale.tolist() == pytest.approx([*scale[1:], 1.0, 1.0])
    turned = obs.clone()
    turned[:, PF_OBSERVATION.index("psi_e")] += 0.7
    act = lambda a, x: a(TensorDict({"observation": x}, batch_size=[len(x)]))["action"]
    assert torch.equal(act(agent.actor, obs), act(agent.actor, turned))
    q = lambda x: agent.critic(
        TensorDict({"observation": x, "action": torch.zeros(len(x), 1)}, batch_size=[len(x)])
    )["state_action_value"]
    assert not torch.equal(q(obs), q(turned))
    moved = obs.clone()
    moved[:, PF_OBSERVATION.index("y_e")] += 1.0
    assert not torch.equal(act(agent.actor, obs), act(agent.actor, moved))
    p = atomic_save(actor_payload(agent, "path_following", d, scale), tmp_path / "a.pt")
    actor, ck = load_actor(p, "path_following", d)
    assert ck["features"] == "course_heading_free"
    assert torch.equal(act(actor, obs), act(agent.actor, obs))

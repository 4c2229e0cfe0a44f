"""An actor with its own widths (``algorithm.actor_hidden``): the critic keeps
``algorithm.hidden``, the checkpoint rebuilds the actor, and off (null) nothing changes."""

import pytest
import torch
from tensordict import TensorDict

from tests.conftest import compose_tiny_pf_target
from usv_marl.agents.actor_critic import ActorCriticAgent
from usv_marl.agents.checkpoint import actor_payload, atomic_save, load_actor
from usv_marl.config import AlgorithmConfig, ConfigError, validate_train


def _widths(module) -> list[int]:
    """The output width of each weight matrix, in order (the last is the output layer)."""
    return [p.shape[0] for n, p in module.named_parameters() if n.endswith("weight")]


def test_the_actor_has_its_own_widths_and_its_checkpoint_rebuilds_it(tmp_path):
    cfg = AlgorithmConfig(name="td3", hidden=[32, 32], actor_hidden=[8, 12], policy_delay=2)
    torch.manual_seed(0)
    agent = ActorCriticAgent(cfg, 6, [-0.5], [0.5], cfg.pf_obs_scale)
    assert _widths(agent.actor) == [8, 12, 1]
    # TD3's twin critics share the module: each of its layers keeps algorithm.hidden
    assert _widths(agent.critic)[:2] == [32, 32]
    obs = torch.randn(16, 6)
    want = agent.actor(TensorDict({"observation": obs}, batch_size=[16]))["action"]
    path = atomic_save(
        actor_payload(agent, "path_following", 6, cfg.pf_obs_scale), tmp_path / "a.pt"
    )
    actor, ck = load_actor(path, "path_following", 6)
    assert ck["hidden"] == [8, 12]
    got = actor(TensorDict({"observation": obs}, batch_size=[16]))["action"]
    assert torch.equal(got, want)


def test_null_builds_the_actor_of_hidden_with_the_same_weights():
    torch.manual_seed(4)
    off = ActorCriticAgent(AlgorithmConfig(hidden=[16, 16]), 6, [-0.5], [0.5])
    torch.manual_seed(4)
    same = ActorCriticAgent(
        AlgorithmConfig(hidden=[16, 16], actor_hidden=[16, 16]), 6, [-0.5], [0.5]
    )
    a, b = off.actor.state_dict(), same.actor.state_dict()
    assert list(a) == list(b) and all(torch.equal(a[k], b[k]) for k in a)
    assert _widths(off.actor) == [16, 16, 1]


_cfg = compose_tiny_pf_target


def test_off_keeps_every_stage_key_and_bad_values_fail_at_start(tmp_path):
    from usv_marl.train import stage_key

    off, null, on = (
        _cfg(tmp_path, *ov)
        for ov in ([], ["algorithm.actor_hidden=null"], ["algorithm.actor_hidden=[8,8]"])
    )
    for i, parent in ((0, None), (1, "parent")):
        k = lambda c, i=i, parent=parent: stage_key(c, c.curriculum.stages[i], parent)
        assert k(off) == k(null) != k(on)
    for bad in ("[0,8]", "[8.5]", "[a]", "[]"):
        with pytest.raises(ConfigError, match=r"^algorithm.actor_hidden: must be null or one or"):
            validate_train(_cfg(tmp_path, f"algorithm.actor_hidden={bad}"))
    with pytest.raises(ConfigError, match=r"^algorithm.hidden: must be one or more layer widths"):
        validate_train(_cfg(tmp_path, "algorithm.hidden=[64.5,64]"))
    # a transferred stage takes its source's actor as it is
    with pytest.raises(
        ConfigError, match=r"^curriculum.stages\[1\].algorithm.actor_hidden: changes"
    ):
        validate_train(_cfg(tmp_path, "+curriculum.stages.1.algorithm={actor_hidden: [8]}"))


def test_a_curriculum_trains_and_transfers_the_small_actor(tmp_path):
    from usv_marl.train import run_curriculum

    previous = torch.get_num_threads()
    try:
        summary = run_curriculum(_cfg(tmp_path, "algorithm.actor_hidden=[8,8]"), tmp_path / "a")
    finally:
        torch.set_num_threads(previous)
    for st in summary["stages"]:
        ck = torch.load(st["actor"], weights_only=True)
        assert ck["hidden"] == [8, 8]
        assert ck["actor"]["module.0.module.1.0.weight"].shape == (8, 6)

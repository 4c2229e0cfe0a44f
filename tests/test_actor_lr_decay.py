"""The actor's learning rate decayed over a stage (``algorithm.actor_lr_decay``): each actor step
is the Adam step at the decayed rate, eager and compiled alike; the stage loop sets the rate
from the stage's frames; off (0) nothing changes, not even a stage key."""

from dataclasses import replace

import pytest
import torch

from tests.conftest import compose_tiny_pf_target
from tests.test_train import _agents, _assert_same_networks, _batch
from usv_marl.agents.actor_critic import ActorCriticAgent
from usv_marl.config import AlgorithmConfig, ConfigError, validate_train


def _actor(agent) -> torch.Tensor:
    return torch.cat(
        [p.detach().flatten() for p in agent.loss.actor_network_params.values(True, True)]
    )


def test_a_scaled_step_is_the_adam_step_at_that_rate():
    """From the same weights and batch, an actor step at scale s moves the actor by s times
    the step at actor_lr: for Adam without weight decay the step is lr m_hat / (sqrt(v_hat) +
    eps), so it is also the step of an agent built with lr = s * actor_lr. The critic's step and
    both Adam states are the undecayed agent's."""
    cfg = replace(AlgorithmConfig(), hidden=[16, 16])
    agents = []
    for c in (cfg, replace(cfg, actor_lr_decay=0.9), replace(cfg, actor_lr=0.25 * cfg.actor_lr)):
        torch.manual_seed(2)
        agents.append(ActorCriticAgent(c, 6, [-0.5], [0.5], c.pf_obs_scale))
    full, decayed, slow = agents
    decayed.set_actor_lr_scale(0.25)
    start = _actor(full)
    torch.manual_seed(3)
    batch = _batch()
    for ag in agents:
        ag.update(batch.clone())
    step_full, step_decayed = _actor(full) - start, _actor(decayed) - start
    assert step_full.abs().max() > 1e-6  # the actor moved
    # to float32 rounding of weights of about 0.1 (an ulp is about 1e-8; the steps are 1e-4)
    tol = {"rtol": 0.0, "atol": 1e-3 * float(step_full.abs().max())}
    torch.testing.assert_close(step_decayed, 0.25 * step_full, **tol)
    torch.testing.assert_close(_actor(decayed), _actor(slow), **tol)
    a, b = (ag.loss.value_network_params.flatten_keys() for ag in (full, decayed))
    assert all(torch.equal(a[k], b[k]) for k in a.keys())
    for sa, sb in zip(full.opt_actor.state.values(), decayed.opt_actor.state.values()):
        assert torch.equal(sa["exp_avg"], sb["exp_avg"])


@pytest.mark.slow
def test_the_compiled_update_reads_the_current_rate():
    """The factor is a tensor of the traced update's state: a rate set after the trace is the
    rate the graph steps with (TD3's two graphs), as the eager agent's is."""
    cfg = replace(
        AlgorithmConfig(),
        name="td3",
        policy_delay=2,
        hidden=[32, 32],
        target_noise=0.0,
        actor_lr_decay=0.9,
    )
    agents = _agents(cfg)
    torch.manual_seed(6)
    batches = [_batch() for _ in range(8)]
    for ag in agents:
        for i, b in enumerate(batches):
            ag.set_actor_lr_scale(1.0 - 0.1 * i)
            ag.update(b)
    assert not agents[1]._traced.fell_back and agents[1]._traced.traces == 2
    _assert_same_networks(agents)


_cfg = compose_tiny_pf_target


def test_off_keeps_every_stage_key_and_a_bad_value_fails_at_start(tmp_path):
    from usv_marl.train import stage_key

    off, zero, on = (
        _cfg(tmp_path, *ov)
        for ov in ([], ["algorithm.actor_lr_decay=0"], ["algorithm.actor_lr_decay=0.9"])
    )
    for i, parent in ((0, None), (1, "parent")):
        k = lambda c, i=i, parent=parent: stage_key(c, c.curriculum.stages[i], parent)
        assert k(off) == k(zero) != k(on)
    assert ActorCriticAgent(AlgorithmConfig(), 6, [-0.5], [0.5])._actor_lr_scale is None
    for bad in ("-0.1", "1.5"):
        with pytest.raises(ConfigError, match=r"^algorithm.actor_lr_decay: must be in \[0, 1\]"):
            validate_train(_cfg(tmp_path, f"algorithm.actor_lr_decay={bad}"))


def test_a_stage_ends_at_the_decayed_rate(tmp_path, monkeypatch):
    """The stage loop sets the factor to 1 - d t / T before each round of updates, t the
    stage's frames so far: in each of the two stages (400 and 200 frames, learning from frame
    100) the rates fall, and both stages end at 1 - d."""
    from usv_marl.train import run_curriculum

    seen = []
    orig = ActorCriticAgent.set_actor_lr_scale
    monkeypatch.setattr(
        ActorCriticAgent,
        "set_actor_lr_scale",
        lambda self, s: (seen.append(s), orig(self, s))[1],
    )
    previous = torch.get_num_threads()
    try:
        run_curriculum(
            _cfg(tmp_path, "algorithm.actor_lr_decay=0.8", transfer_frames=200),
            tmp_path / "a",
        )
    finally:
        torch.set_num_threads(previous)
    rises = [i for i in range(1, len(seen)) if seen[i] > seen[i - 1]]
    assert len(rises) == 1  # the transfer starts again from its own first frames
    source, target = seen[: rises[0]], seen[rises[0] :]
    assert source[0] == pytest.approx(1 - 0.8 * 100 / 400, abs=0.03)
    assert target[0] == pytest.approx(1 - 0.8 * 100 / 200, abs=0.03)
    assert source[-1] == pytest.approx(0.2) and target[-1] == pytest.approx(0.2)

"""The actor's spatial smoothness term (``algorithm.actor_spatial_penalty``): each actor step
pays W mean(((pi(s) - pi(s + eps)) / half)^2), eps ~ N(0, (sigma * scale)^2) per input."""

from dataclasses import replace

import pytest
import torch
from tensordict import TensorDict
from test_actor_rate import DT, K, _stepped_batch
from test_train import stage_keys, train_cfg

from usv_marl.agents.actor_critic import SPATIAL_NOISE, ActorCriticAgent
from usv_marl.config import AlgorithmConfig


def _agent(cfg: AlgorithmConfig, seed: int = 0) -> ActorCriticAgent:
    torch.manual_seed(seed)
    return ActorCriticAgent(cfg, 6, [-0.5], [0.5], cfg.pf_obs_scale, control_period=DT)


def test_the_term_is_the_squared_gap_to_a_nearby_observations_action():
    w = 2.0
    agent = _agent(AlgorithmConfig(hidden=[32, 32], actor_spatial_penalty=w))
    b = _stepped_batch(128, 1)
    noise = 0.1 * torch.randn(128, 6)
    b[SPATIAL_NOISE] = noise
    with torch.no_grad():
        (got,) = agent._behaviour_terms(b)
        a = agent.actor(TensorDict({"observation": b["observation"]}, [128]))["action"]
        near = agent.actor(TensorDict({"observation": b["observation"] + noise}, [128]))["action"]
    torch.testing.assert_close(got, w * (((a - near) / 0.5) ** 2).mean())
    assert float(got) > 0


def test_the_noise_is_drawn_per_input_in_its_obs_scale():
    cfg = AlgorithmConfig(hidden=[32, 32], actor_spatial_penalty=1.0, actor_spatial_sigma=0.05)
    agent = _agent(cfg)
    seen = {}

    def step(batch, actor_step):
        seen["b"] = batch
        return 0.0, 0.0, 0.0

    agent._update_step = step
    agent.update(_stepped_batch(20000, 3))
    std = seen["b"][SPATIAL_NOISE].std(0)
    want = 0.05 * torch.tensor(cfg.pf_obs_scale)
    torch.testing.assert_close(std, want, rtol=0.03, atol=0.0)


def test_the_term_lowers_the_gain_to_its_analytic_optimum_for_every_seed():
    """With a = k y_e and the bandit's Q = 1 - 4 (a - K y_e)^2 (so the actor loss, scaled to
    magnitude 1, stays near -1), the objective is E[1 - 4 (k - K)^2 y_e^2] - W k^2 E[eps_y^2] /
    half^2, whose best gain is k* = K 8 E[y_e^2] / (8 E[y_e^2] + 2 W E[eps_y^2] / half^2). For
    y_e ~ U(-15, 15) m (E[y_e^2] = 75), eps_y of std 0.05 * 10 m (E = 0.25 m^2), half = 0.5
    rad/s and W = 300: 0.5 K. The gain is measured by central differences in y_e; the same
    updates from the same start, for every seed (0.55-0.62 here, AMD EPYC: the actor loss is
    divided by |Q|, a little below 1, which weakens the term a little)."""
    w = 300.0
    want = 8 * 75.0 / (8 * 75.0 + 2 * w * 0.25 / 0.25)
    test = _stepped_batch(512, 99)["observation"]
    dy = torch.zeros(1, 6)
    dy[0, 2] = 0.5
    for seed in (0, 1, 2):
        gains = []
        for penalty in (0.0, w):
            cfg = AlgorithmConfig(hidden=[32, 32], actor_lr=1e-3, critic_lr=3e-3)
            agent = _agent(replace(cfg, actor_spatial_penalty=penalty), seed)
            for k in range(400):
                agent.update(_stepped_batch(64, 1000 * seed + k))
            with torch.no_grad():
                hi = agent.actor(TensorDict({"observation": test + dy}, [512]))["action"]
                lo = agent.actor(TensorDict({"observation": test - dy}, [512]))["action"]
            gain = (hi - lo) / 1.0
            mid = test[:, 2].abs() < 10  # away from the bounds, where tanh flattens the free actor
            gains.append(float(gain[mid].mean()))
        free, smooth = gains
        assert abs(free - K) < 0.3 * K, (seed, free)
        assert 0.7 * want < smooth / free < 1.4 * want, (seed, free, smooth, want)


def test_the_term_enters_the_stage_key_only_when_it_is_on():
    def keys(*ov):
        return stage_keys("+experiment=pf_target", *ov)

    off = keys()
    assert keys("algorithm.actor_spatial_penalty=0", "algorithm.actor_spatial_sigma=0.1") == off
    on = keys("algorithm.actor_spatial_penalty=1.0")
    assert all(a != b for a, b in zip(on, off, strict=True))
    assert keys("algorithm.actor_spatial_penalty=1.0", "algorithm.actor_spatial_sigma=0.1") != on


@pytest.mark.parametrize(
    "override, key",
    [
        ("algorithm.actor_spatial_penalty=-1", "algorithm.actor_spatial_penalty"),
        ("algorithm.actor_spatial_sigma=0", "algorithm.actor_spatial_sigma"),
    ],
)
def test_bad_values_fail_naming_the_key(override, key):
    from usv_marl.config import ConfigError, validate_train

    with pytest.raises(ConfigError, match=f"^{key}"):
        validate_train(train_cfg("+experiment=pf_target", override))

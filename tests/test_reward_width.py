"""The width sigma_y of r_ye = exp(-0.5 (y_e / sigma_y)^2) (a stage's reward.sigma_y; the letter's
kernel is sigma_y = 1 m): the reward, the envs, the stage key, bad values, and the carried buffer."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from tests.conftest import CONF_DIR
from usv_marl.agents.checkpoint import CheckpointError, atomic_save
from usv_marl.config import ConfigError, validate_train
from usv_marl.envs import usv_fleet_v0
from usv_marl.rewards import SOURCE_REWARD, PFRewardParams, pf_reward
from usv_marl.stage_loop import NStep, carried_replay
from usv_marl.train import stage_key


def _terms(y_e, sigma_y=None):
    n = y_e.numel()
    p = SOURCE_REWARD if sigma_y is None else PFRewardParams(1.0, 1.0, 0.0, sigma_y)
    return pf_reward(torch.full((n,), -40.0), y_e, torch.zeros(n), torch.zeros(n), p)


def test_the_letters_width_is_the_letters_reward_bit_for_bit():
    y_e = torch.linspace(-15.0, 15.0, 301)
    got = _terms(y_e)
    assert torch.equal(got.parts[:, 1], torch.exp(-0.5 * y_e * y_e))
    assert torch.equal(got.reward, _terms(y_e, 1.0).reward)


@pytest.mark.parametrize("sigma_y", [0.5, 2.0])
def test_r_ye_falls_to_exp_minus_half_at_one_width(sigma_y):
    y_e = torch.tensor([0.0, sigma_y, -sigma_y, 2 * sigma_y])
    r_ye = _terms(y_e, sigma_y).parts[:, 1]
    want = torch.tensor([1.0, math.exp(-0.5), math.exp(-0.5), math.exp(-2.0)])
    torch.testing.assert_close(r_ye, want)


def test_the_env_rewards_with_its_width():
    """PettingZoo env with sigma_y = 0.5 m: every step's unit_r_ye is exp(-0.5 (y_e / 0.5)^2)
    of the observation's y_e, and its reward adds lambda_y times it."""
    env = usv_fleet_v0.parallel_env(num_followers=0, max_steps=200, sigma_y=0.5, initial_y_e=-1.0)
    env.reset(seed=0)
    y_e, unit, reward, r_xe = [], [], [], []
    for _ in range(200):
        obs, rew, term, trunc, info = env.step({"leader_0": np.array([0.05], np.float32)})
        y_e.append(float(obs["leader_0"][2]))
        unit.append(info["leader_0"]["unit_r_ye"])
        reward.append(rew["leader_0"])
        r_xe.append(info["leader_0"]["r_xe"])
        if term["leader_0"] or trunc["leader_0"]:
            break
    y_e, unit = np.array(y_e), np.array(unit)
    assert np.ptp(y_e) > 0.5  # the run crosses a range of offsets
    np.testing.assert_allclose(unit, np.exp(-0.5 * (y_e / 0.5) ** 2), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(reward, np.array(r_xe) + unit, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_a_bad_width_fails_with_one_line_naming_the_key(bad):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(
            "train",
            overrides=["+experiment=pf_target", f"curriculum.stages.0.reward.sigma_y={bad}"],
        )
    with pytest.raises(ConfigError, match=r"^curriculum\.stages\[0\]\.reward\.sigma_y: ") as e:
        validate_train(cfg)
    assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match=r"^sigma_y: "):
        usv_fleet_v0.parallel_env(num_followers=0, sigma_y=bad)


def test_the_width_enters_the_stage_key_only_off_the_letters():
    def key(*ov):
        with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
            cfg = compose("train", overrides=["+experiment=pf_source", *ov])
        return stage_key(cfg, cfg.curriculum.stages[0], None)

    assert key() == key("curriculum.stages.0.reward.sigma_y=1.0")
    assert key() != key("curriculum.stages.0.reward.sigma_y=0.5")


def test_a_carried_buffer_of_another_width_is_refused(tmp_path):
    """algorithm.transfer_replay relabels by weighting the stored unit parts: a buffer whose
    unit_r_ye has another width cannot be relabelled, and says so in one line."""
    path = atomic_save(
        {"format": 1, "n_step": 10, "gamma": 0.99, "sigma_y": 0.5, "transitions": {}},
        tmp_path / "replay.pt",
    )
    target = PFRewardParams(0.5, 1.5, 0.02, 1.0)
    with pytest.raises(CheckpointError, match="sigma_y = 0.5 m") as e:
        carried_replay(path, NStep(10, 0.99), target, "cpu")
    assert "\n" not in str(e.value)

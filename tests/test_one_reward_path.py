"""The env and the evaluation give the same reward for the same episode: one reward path.

The evaluation (``simulate_pf``, ``simulate_route``) drives ``FleetTask``, the envs' task
logic, from given conditions (``FleetTask.reset_to``) and reads its observations and rewards;
the PettingZoo env resets the same task from its config. Here one episode of ``paper_pf``
runs through the evaluation under ILOS (and CLOS), then through the PettingZoo env, which is
given the evaluation's r_d as its actions; both must see the same vessel and the same reward at
every step, and the env's reward parts must add up to its reward.
"""

import numpy as np
import pytest
import torch

from usv_marl.config import (
    ControllerConfig,
    DisturbanceConfig,
    GuidanceConfig,
    SimConfig,
    UncertaintyConfig,
    VesselConfig,
)
from usv_marl.envs import usv_fleet_v0
from usv_marl.guidance import make_guidance
from usv_marl.rewards import (
    PF_REWARD_BASIS,
    PF_REWARD_PARTS,
    SOURCE_REWARD,
    TARGET_REWARD,
    PFRewardParams,
    pf_reward_from_basis,
)
from usv_marl.rollout import BaselineGuidance, Plant, simulate_pf, simulate_route

STEPS = 600  # 30 s of the letter's 60 s scenario


def _evaluation(law: str, route=None):
    plant = Plant(
        VesselConfig(), ControllerConfig(), SimConfig(), DisturbanceConfig(), UncertaintyConfig()
    )
    guidance = BaselineGuidance(make_guidance(GuidanceConfig(name=law)))
    if route is None:
        return simulate_pf(
            plant, guidance, (0.0, 0.0), (100.0, 0.0), (0.0, -10.0, 0.0), 1.0, STEPS * 0.05
        )
    wp = torch.tensor(route)
    return simulate_route(
        plant, guidance, wp, len(route) - 2, 5.0, "circle", (0.0, -10.0, 0.0), 1.0, STEPS * 0.05
    )


def _env_rewards(
    actions: np.ndarray, route=None, p=TARGET_REWARD, basis: list | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    env = usv_fleet_v0.parallel_env(
        num_followers=0,
        max_steps=STEPS,
        lambda_x=p.lambda_x,
        lambda_y=p.lambda_y,
        c=p.c,
        **({"route": route} if route is not None else {}),
    )
    env.reset(seed=0)
    rewards, y_e, parts = [], [], []
    for a in actions:
        obs, rew, term, trunc, info = env.step({"leader_0": np.array([a], np.float32)})
        rewards.append(rew["leader_0"])
        y_e.append(float(obs["leader_0"][2]))
        parts.append([info["leader_0"][k] for k in PF_REWARD_PARTS])
        if basis is not None:
            basis.append([info["leader_0"][k] for k in PF_REWARD_BASIS])
        if term["leader_0"] or trunc["leader_0"]:
            break
    return np.array(rewards), np.array(y_e), np.array(parts)


@pytest.mark.parametrize("law", ["ilos", "clos"])
def test_env_and_evaluation_give_the_same_reward_at_every_step(law):
    s = _evaluation(law)
    r_d = s["r_d"][:, 0]
    rewards, y_e, parts = _env_rewards(r_d)
    assert len(rewards) == STEPS
    # the same vessel: y_e after each step
    np.testing.assert_allclose(y_e[:-1], s["y_e"][1:, 0], atol=1e-4)
    # the same reward at every step, the first (r_d_dot = r_d,0 / dt) included
    np.testing.assert_allclose(rewards, s["reward_target"][:, 0], rtol=1e-4, atol=1e-4)
    assert abs(rewards[0] - s["reward_target"][0, 0]) < 1e-4
    # the env reports the parts of r_PF (lambda_x r_xe, lambda_y r_ye, r_psi_e, -c r_d_dot^2),
    # which add up to its reward
    np.testing.assert_allclose(parts.sum(-1), rewards, atol=1e-5)
    assert parts[0, 3] < -1.0  # the first step's r_d_dot is r_d,0 / dt


def test_the_unit_weight_parts_relabel_a_step_with_any_reward():
    """The env's unit-weight parts (PF_REWARD_BASIS) of a run under the target reward give,
    weighted, the reward of the same steps under the source reward and under a third one:
    what algorithm.transfer_replay relies on. The first step's r_d_dot is large, and psi_e
    passes 90 deg, so both branches and the rate term count."""
    r_d = np.concatenate([np.full(100, 0.5), np.full(100, -0.5)])  # a hard turn and back
    basis = []
    target, _, _ = _env_rewards(r_d, basis=basis)
    b = torch.tensor(basis, dtype=torch.float64)
    assert (b[:, 2] < 0).any() and (b[:, 2] == 0).any()  # both branches of r_PF
    for p in (TARGET_REWARD, SOURCE_REWARD, PFRewardParams(0.3, 2.0, 0.5)):
        rewards = target if p == TARGET_REWARD else _env_rewards(r_d, p=p)[0]
        got = pf_reward_from_basis(b, p).numpy()
        np.testing.assert_allclose(got, rewards, rtol=1e-5, atol=1e-5)
    assert np.abs(_env_rewards(r_d, p=SOURCE_REWARD)[0] - target).max() > 0.1


def test_the_same_reward_along_a_route_through_a_leg_switch():
    route = [[0.0, 0.0], [20.0, 0.0], [20.0, 40.0]]
    s = _evaluation("ilos", route)
    assert s["leg"][:, 0].max() == 1  # the switch happens inside the compared steps
    rewards, _, _ = _env_rewards(s["r_d"][:, 0], route)
    n = len(rewards)
    np.testing.assert_allclose(rewards, s["reward_target"][:n, 0], rtol=1e-4, atol=1e-4)


def test_the_info_r_d_is_the_command_the_next_rate_penalty_reads():
    """info["r_d"] after a step is the command it applied (0 at reset): with it the rate
    penalty of the next step is -c ((r_d,k - r_d,k-1) / dt)^2 (docs/envs.md, Infos)."""
    p = TARGET_REWARD
    env = usv_fleet_v0.parallel_env(
        num_followers=0, lambda_x=p.lambda_x, lambda_y=p.lambda_y, c=p.c
    )
    _, info = env.reset(seed=0)
    assert info["leader_0"]["r_d"] == 0.0
    dt = env.task.dt
    for a in (0.1, -0.05, 0.2, 0.2):
        prev = info["leader_0"]["r_d"]
        _, _, _, _, info = env.step({"leader_0": np.array([a], np.float32)})
        assert info["leader_0"]["r_d"] == pytest.approx(a)
        want = -p.c * ((a - prev) / dt) ** 2
        assert info["leader_0"]["rate_penalty"] == pytest.approx(want, rel=1e-5, abs=1e-7)

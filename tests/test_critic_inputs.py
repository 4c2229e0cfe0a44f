"""The asymmetric critic (``algorithm.critic_previous_action``): the critic of a path-following
stage also reads the previous command r_d,k-1 (the env's info "r_d"), on which the target
reward's rate penalty depends and which X_PF does not carry; the actor does not read it."""

import torch
from tensordict import TensorDict

from usv_marl.agents.actor_critic import PREVIOUS_ACTION, ActorCriticAgent
from usv_marl.config import AlgorithmConfig
from usv_marl.envs.torchrl_env import UsvFleetEnv
from usv_marl.stage_loop import NStep, group_transitions


def _rollout(steps: int, num_envs: int = 3, max_steps: int = 4):
    env = UsvFleetEnv(
        num_envs=num_envs, task="path_following", num_followers=0, max_steps=max_steps, sim={}
    )
    td = env.reset()
    g = torch.Generator().manual_seed(0)
    out = []
    for _ in range(steps):
        td["leader", "action"] = 0.5 * (2 * torch.rand(num_envs, 1, 1, generator=g) - 1)
        td, td_next = env.step_and_maybe_reset(td)
        out.append(td)
        td = td_next
    return out


def test_transitions_carry_the_previous_command_now_and_next():
    tds = _rollout(6)
    for k, td in enumerate(tds):
        tr = group_transitions(td, "leader", (PREVIOUS_ACTION,))
        a = td["leader", "action"].reshape(-1)
        # next: the command this step applied
        torch.testing.assert_close(tr[("next", *PREVIOUS_ACTION)], a)
        # now: the one before, 0 at the start of an episode (max_steps 4: steps 0 and 4)
        want = torch.zeros_like(a) if k % 4 == 0 else tds[k - 1]["leader", "action"].reshape(-1)
        torch.testing.assert_close(tr[PREVIOUS_ACTION], want)
    # without inputs, the transitions are the plain ones
    assert PREVIOUS_ACTION not in group_transitions(tds[0], "leader").keys(True)


def test_n_step_transitions_take_the_previous_command_of_the_step_n_later():
    tds = _rollout(3, max_steps=100)
    ns = NStep(3, 0.9, (PREVIOUS_ACTION,))
    outs = [ns.push(group_transitions(td, "leader", (PREVIOUS_ACTION,))) for td in tds]
    assert outs[0] is None and outs[1] is None
    torch.testing.assert_close(
        outs[2][("next", *PREVIOUS_ACTION)], tds[2]["leader", "action"].reshape(-1)
    )
    torch.testing.assert_close(
        outs[2]["next", "observation"], tds[2]["next", "leader", "observation"].reshape(3, -1)
    )


def test_the_critic_reads_the_previous_command_and_the_actor_does_not():
    torch.manual_seed(0)
    cfg = AlgorithmConfig(hidden=[32, 32])
    agent = ActorCriticAgent(cfg, 6, [-0.5], [0.5], critic_previous_action=True)
    assert agent.critic.in_keys == ["observation", PREVIOUS_ACTION, "action"]
    assert agent.actor.in_keys == ["observation"]
    n = 64
    obs = torch.randn(n, 6)
    td = TensorDict(
        {"observation": obs, "action": torch.zeros(n, 1), "info": {"r_d": torch.zeros(n)}}, [n]
    )
    q0 = agent.critic(td.clone())["state_action_value"]
    td["info", "r_d"] = torch.full((n,), 0.4)
    q1 = agent.critic(td.clone())["state_action_value"]
    assert not torch.allclose(q0, q1)
    # a DDPG update with the previous command in the batch, now and next
    batch = td.clone()
    batch["next"] = TensorDict(
        {
            "observation": obs,
            "info": {"r_d": torch.zeros(n)},
            "reward": torch.ones(n, 1),
            "done": torch.zeros(n, 1, dtype=torch.bool),
            "terminated": torch.zeros(n, 1, dtype=torch.bool),
        },
        [n],
    )
    losses = agent.update(batch)
    assert torch.isfinite(losses["loss_critic"]) and torch.isfinite(losses["loss_actor"])

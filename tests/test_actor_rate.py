"""The actor's rate penalty (``algorithm.actor_rate_penalty``): each actor step pays
c_a ((pi(s') - pi(s)) / dt)^2, s' the observation one control period after s."""

from dataclasses import replace

import pytest
import torch
from tensordict import TensorDict
from test_critic_inputs import _rollout
from test_prior import _observations
from test_train import stage_keys

from usv_marl.agents.actor_critic import NEXT_STEP_OBSERVATION, ActorCriticAgent
from usv_marl.agents.prior import ObservationLaw
from usv_marl.config import AlgorithmConfig
from usv_marl.geometry import PF_OBSERVATION
from usv_marl.stage_loop import NStep, group_transitions

DT = 0.05  # s, the control period
K = 0.03  # rad/s per m, the bandit's best gain without the penalty
DY = 0.25  # m, std of y_e's move over one control period


def _stepped_batch(n: int, seed: int) -> TensorDict:
    """Bandit transitions (every one terminal, so Q(s, a) = r(s, a)) whose best command is the
    gain K times y_e, r = 1 - 4 (a - K y_e)^2, and whose observation one step later has y_e
    moved by a N(0, DY^2) step (while "next" is a far one, as an n-step "next" is)."""
    g = torch.Generator().manual_seed(seed)
    obs = _observations(n, seed)
    a = torch.rand(n, 1, generator=g) - 0.5
    step = torch.zeros(n, 6)
    step[:, 2] = DY * torch.randn(n, generator=g)
    end = torch.ones(n, 1, dtype=torch.bool)
    r = 1 - 4 * (a - K * obs[:, 2:3]) ** 2
    nxt = {"observation": _observations(n, seed + 1), "reward": r, "done": end, "terminated": end}
    return TensorDict(
        {"observation": obs, "action": a, NEXT_STEP_OBSERVATION: obs + step, "next": nxt}, [n]
    )


@pytest.mark.parametrize("l1", [False, True])
def test_the_penalty_is_the_squared_or_absolute_rate_of_the_actors_command(l1):
    torch.manual_seed(0)
    c = 0.02
    agent = ActorCriticAgent(
        AlgorithmConfig(actor_rate_penalty=c, actor_rate_l1=l1),
        6,
        [-0.5],
        [0.5],
        None,
        "cpu",
        control_period=DT,
    )
    b = _stepped_batch(128, 1)
    b[NEXT_STEP_OBSERVATION] = b["observation"] + 0.02 * torch.randn(128, 6)
    with torch.no_grad():
        now = agent.actor(TensorDict({"observation": b["observation"]}, [128]))["action"]
        later = agent.actor(TensorDict({"observation": b[NEXT_STEP_OBSERVATION]}, [128]))["action"]
        got = agent._rate_penalty(b)
    rate = (later - now) / DT
    want = c * (rate.abs() if l1 else rate**2).mean()
    torch.testing.assert_close(got, want)
    assert float(got) > 0


def test_the_penalty_needs_the_control_period():
    with pytest.raises(ValueError, match="^algorithm.actor_rate_penalty needs the control period"):
        ActorCriticAgent(AlgorithmConfig(actor_rate_penalty=0.02), 6, [-0.5], [0.5])


def test_n_step_transitions_keep_the_observation_one_step_later():
    tds = _rollout(3, max_steps=100)
    for n in (1, 3):
        ns = NStep(n, 0.9, (), keep_next_step=True)
        outs = [ns.push(group_transitions(td, "leader")) for td in tds]
        out = outs[n - 1]
        # "next" is n steps later, NEXT_STEP_OBSERVATION one step later, for any n
        torch.testing.assert_close(
            out["next", "observation"], tds[n - 1]["next", "leader", "observation"].reshape(3, -1)
        )
        torch.testing.assert_close(
            out[NEXT_STEP_OBSERVATION], tds[0]["next", "leader", "observation"].reshape(3, -1)
        )
    # off, the transitions are the plain ones
    out = NStep(3, 0.9).push(group_transitions(tds[0], "leader"))
    assert out is None
    assert NEXT_STEP_OBSERVATION not in NStep(1, 0.9).push(group_transitions(tds[0], "leader"))


def test_the_penalty_lowers_the_gain_to_its_analytic_optimum_for_every_seed():
    """With a = k y_e the bandit's objective is E[1 - 4 (k - K)^2 y_e^2] - c E[(k dy / dt)^2];
    its best gain is k* = K 8 E[y_e^2] / (8 E[y_e^2] + 2 c E[dy^2] / dt^2), for y_e ~ U(-15, 15)
    m (E[y_e^2] = 75) and c = 20: 0.375 K. The command's rate is k |dy| / dt, so the ratio of
    the penalised actor's rate to the free one's is k* / K. The same updates from the same start,
    for every seed (about 0.40-0.45 here, Intel Xeon: tanh flattens the free actor near the
    bound)."""
    c = 20.0
    want = 8 * 75.0 / (8 * 75.0 + 2 * c * DY**2 / DT**2)
    test = _stepped_batch(512, 99)
    obs = TensorDict({"observation": test["observation"]}, [512])
    nxt = TensorDict({"observation": test[NEXT_STEP_OBSERVATION]}, [512])
    for seed in (0, 1, 2):
        rates = []
        for penalty in (0.0, c):
            torch.manual_seed(seed)
            cfg = AlgorithmConfig(hidden=[32, 32], actor_lr=1e-3, critic_lr=3e-3)
            agent = ActorCriticAgent(
                replace(cfg, actor_rate_penalty=penalty),
                6,
                [-0.5],
                [0.5],
                cfg.pf_obs_scale,
                control_period=DT,
            )
            for k in range(400):
                agent.update(_stepped_batch(64, 1000 * seed + k))
            with torch.no_grad():
                a, a1 = agent.actor(obs.clone())["action"], agent.actor(nxt.clone())["action"]
            rates.append(float(((a1 - a) / DT).abs().mean()))
            if not penalty:  # the free actor learned the gain K
                err = (a - K * test["observation"][:, 2:3]).abs().mean()
                assert float(err) < 0.06, (seed, float(err))
        free, penalised = rates
        assert 0.8 * want < penalised / free < 1.3 * want, (seed, free, penalised, want)


def test_the_penalty_enters_the_stage_key_only_when_it_is_on():
    def keys(*ov):
        return stage_keys("+experiment=pf_target", *ov)

    off = keys()
    assert keys("algorithm.actor_rate_penalty=0") == off
    on = keys("algorithm.actor_rate_penalty=0.02")
    assert all(a != b for a, b in zip(on, off))  # every stage, the source one too
    # the L1 price: off keeps every key, on changes them
    assert keys("algorithm.actor_rate_penalty=0.02", "algorithm.actor_rate_l1=false") == on
    l1 = keys("algorithm.actor_rate_penalty=0.02", "algorithm.actor_rate_l1=true")
    assert all(a != b for a, b in zip(l1, on))


@pytest.mark.slow
def test_the_compiled_update_keeps_the_actor_loss_terms():
    """algorithm.compile=true traces the actor loss's extra terms (the rate penalty, the
    transfer anchor, the pull toward the prior's law), all three on in one update, with the
    rest of the update, without falling back to eager: the actor parameters they read are the
    loss's, the graph's state. After the same updates every network and Adam state equals the
    eager agent's to float tolerance (one compile for the three: a term the graph dropped or
    froze would move the compiled agent's actor away from the eager one's)."""
    from test_train import _assert_same_networks

    cfg = AlgorithmConfig(hidden=[32, 32], actor_rate_penalty=20.0)
    agents = []
    for compile_ in (False, True):
        torch.manual_seed(5)
        ag = ActorCriticAgent(
            replace(cfg, compile=compile_), 6, [-0.5], [0.5], cfg.pf_obs_scale, control_period=DT
        )
        ag.anchor_to(1.0)
        ag.pull_to(ObservationLaw.named("clos", PF_OBSERVATION), 1.0, 3.0)
        agents.append(ag)
    batches = [_stepped_batch(64, k) for k in range(5)]
    for ag in agents:
        for b in batches:
            ag.update(b)
    assert agents[1]._traced.traces == 1 and not agents[1]._traced.fell_back
    _assert_same_networks(agents)

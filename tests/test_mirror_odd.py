"""A mirror-odd PFACN (``algorithm.pf_mirror_odd``, ``agents.actor_critic.MirrorOdd``): the actor
g(X) = (f(X) - f(M X)) / 2, odd under the mirror M about the path, as LOS and CLOS are."""

import math
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from usv_marl.agents.actor_critic import ActorCriticAgent, make_actor
from usv_marl.agents.checkpoint import CheckpointError, actor_payload, atomic_save, load_actor
from usv_marl.config import AlgorithmConfig, GuidanceConfig
from usv_marl.geometry import (
    PF_MIRROR_FLIPS,
    PF_OBSERVATION_INTEGRAL,
    PathErrors,
    path_errors,
    pf_integral_rate,
    pf_mirror,
    pf_observation,
)
from usv_marl.guidance import make_guidance
from usv_marl.vessel import VesselState


def _observations(n: int, seed: int, dim: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    lo = torch.tensor([-math.pi, -0.5, -15.0, -1.5, -150.0, -1.6, -5.0][:dim])
    hi = torch.tensor([math.pi, 0.5, 15.0, 1.5, 0.0, 1.6, 5.0][:dim])
    return lo + (hi - lo) * torch.rand(n, dim, generator=g)


@torch.no_grad()
def _act(actor, obs: torch.Tensor) -> torch.Tensor:
    return actor(TensorDict({"observation": obs}, batch_size=obs.shape[:-1]))["action"][..., 0]


def test_the_mirror_is_the_reflection_of_the_vessel_about_its_path():
    """M's signs are what reflecting the scene about the path does to the errors of Fig. 2: the
    position mirrored across the path's line, psi -> 2 gamma_p - psi, v -> -v, r -> -r."""
    g = torch.Generator().manual_seed(0)
    n = 64
    rnd = lambda lo, hi: lo + (hi - lo) * torch.rand(n, generator=g, dtype=torch.float64)
    start = torch.stack((rnd(-50, 50), rnd(-50, 50)), -1)
    gamma = rnd(-math.pi, math.pi)
    end = start + 100.0 * torch.stack((torch.cos(gamma), torch.sin(gamma)), -1)
    s = VesselState(
        rnd(-80, 80),
        rnd(-80, 80),
        rnd(-math.pi, math.pi),
        rnd(0, 1.5),
        rnd(-0.3, 0.3),
        rnd(-0.5, 0.5),
    )
    # reflect (x, y) across the line through start with direction gamma
    d = torch.stack((s.x, s.y), -1) - start
    t = torch.stack((torch.cos(gamma), torch.sin(gamma)), -1)
    along = (d * t).sum(-1, keepdim=True)
    p = start + 2 * along * t - d
    mirrored = VesselState(p[:, 0], p[:, 1], 2 * gamma - s.psi, s.u, -s.v, -s.r)
    # y_int flips too: started at 0, it integrates a rate that is odd in (y_e, y_int)
    y_e, y_int = rnd(-2, 2), rnd(-1, 1)
    torch.testing.assert_close(pf_integral_rate(-y_e, -y_int), -pf_integral_rate(y_e, y_int))
    x = pf_observation(path_errors(s, end, gamma), y_int)
    xm = pf_observation(path_errors(mirrored, end, gamma), -y_int)
    torch.testing.assert_close(xm, x * torch.tensor(pf_mirror(7), dtype=torch.float64))
    assert set(PF_MIRROR_FLIPS) <= set(PF_OBSERVATION_INTEGRAL)
    assert pf_mirror(6) == pf_mirror(7)[:6]
    with pytest.raises(ValueError, match="X_PF has 6 or 7 inputs, got 5"):
        pf_mirror(5)


@pytest.mark.parametrize("course_lead", [0.0, 0.75])
def test_course_based_los_is_odd_under_the_mirror(course_lead):
    """The classical law the recipe clones and pulls toward is itself mirror-odd: an odd actor
    can represent it exactly."""
    obs = _observations(256, 1, 6)
    law = make_guidance(GuidanceConfig(name="clos", course_lead=course_lead))
    errors = lambda o: PathErrors(
        x_e=o[:, 4], y_e=o[:, 2], psi_e=o[:, 0], x_e_dot=o[:, 5], y_e_dot=o[:, 3], psi_e_dot=o[:, 1]
    )
    r_d, _ = law.step(None, errors(obs), None, None, None, 0.05)
    r_m, _ = law.step(None, errors(obs * torch.tensor(pf_mirror(6))), None, None, None, 0.05)
    torch.testing.assert_close(r_m, -r_d)


@pytest.mark.parametrize("dim", [6, 7])
@pytest.mark.parametrize("features", [None, "course"])
def test_the_actor_is_exactly_odd_and_keeps_the_plain_actors_parameters(dim, features):
    scale = [3.1416, 0.5, 10.0, 1.0, 100.0, 1.0, 5.0][:dim]
    torch.manual_seed(0)
    odd = make_actor(dim, [-0.5], [0.5], (32, 32), scale, features=features, mirror_odd=True)
    torch.manual_seed(0)
    plain = make_actor(dim, [-0.5], [0.5], (32, 32), scale, features=features)
    so, sp = odd.state_dict(), plain.state_dict()
    # the same parameter names and initial weights; the mirror itself is not saved
    assert list(so) == list(sp) and all(torch.equal(so[k], sp[k]) for k in so)
    obs = _observations(512, 2, dim)
    m = torch.tensor(pf_mirror(dim))
    a, a_m = _act(odd, obs), _act(odd, obs * m)
    # odd to rounding: TanhModule maps tanh to [low, high] as low + (high - low)(t + 1) / 2
    torch.testing.assert_close(a_m, -a, rtol=0, atol=1e-6)
    assert float(a.abs().max()) <= 0.5 and float(a.std()) > 0  # bounded, and not nil
    # on the mirror's fixed points (the vessel on the path, parallel to it) the command is 0
    fixed = obs * (m > 0)
    assert torch.equal(_act(odd, fixed), torch.zeros(512))
    # the odd actor is the plain network's mirror average before the tanh
    with torch.no_grad():
        p, p_m = (plain[0](TensorDict({"observation": o}, [512]))["param"] for o in (obs, obs * m))
    torch.testing.assert_close(a, 0.5 * torch.tanh(0.5 * (p - p_m))[..., 0])
    with pytest.raises(ValueError, match="needs bounds -high = low"):
        make_actor(dim, [-0.2], [0.5], (8,), scale, mirror_odd=True)


def test_the_checkpoint_records_it_and_rebuilds_the_odd_actor(tmp_path):
    cfg = AlgorithmConfig(hidden=[16, 16])
    torch.manual_seed(0)
    agent = ActorCriticAgent(cfg, 6, [-0.5], [0.5], cfg.pf_obs_scale, mirror_odd=True)
    obs = _observations(64, 3, 6)
    want = _act(agent.actor, obs)
    p = atomic_save(actor_payload(agent, "path_following", 6, cfg.pf_obs_scale), tmp_path / "a.pt")
    actor, ck = load_actor(p, "path_following", 6)
    assert ck["mirror_odd"] is True
    assert torch.equal(_act(actor, obs), want)
    # a plain actor writes the checkpoint format it always had, and its weights deploy as the
    # odd law when the checkpoint says so
    plain = ActorCriticAgent(cfg, 6, [-0.5], [0.5], cfg.pf_obs_scale)
    ck = actor_payload(plain, "path_following", 6, cfg.pf_obs_scale)
    assert "mirror_odd" not in ck
    q = atomic_save({**ck, "mirror_odd": True}, tmp_path / "b.pt")
    odd, _ = load_actor(q, "path_following", 6)
    m = torch.tensor(pf_mirror(6))
    torch.testing.assert_close(_act(odd, obs * m), -_act(odd, obs), rtol=0, atol=1e-6)
    gap = _act(plain.actor, obs * m) + _act(plain.actor, obs)
    assert float(gap.abs().max()) > 1e-3  # the free network is not odd


RECIPE_LIKE = (
    "algorithm=td3",
    "algorithm.hidden=[32,32]",
    "algorithm.prior=clos",
    "algorithm.prior_frames=100",
    "algorithm.prior_fit_updates=10",
    "algorithm.prior_critic_updates=10",
    "algorithm.prior_pull=1.0",
    "algorithm.prior_pull_course_lead=0.75",
    "algorithm.pf_features=course",
    "algorithm.actor_rate_penalty=0.02",
    "env.pf_integral=true",
    "+curriculum.stages.1.algorithm={transfer_actor_anchor: 1.0}",
)


def test_the_option_enters_the_path_following_keys_only_and_transfers_only_to_its_kind(tmp_path):
    from hydra import compose, initialize_config_dir

    from tests.conftest import CONF_DIR, before_option, formation_key_ignores, tiny_pf_target
    from usv_marl.agents.actor_guidance import load_pf_guidance
    from usv_marl.config import ConfigError, validate_train
    from usv_marl.stage_loop import train_stage
    from usv_marl.train import run_curriculum, stage_key

    def cfg(*ov, experiment=()):
        with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
            return compose("train", overrides=[*tiny_pf_target(tmp_path, 100), *ov, *experiment])

    off, on = cfg(), cfg("algorithm.pf_mirror_odd=true")
    before = before_option(off, "algorithm", "pf_mirror_odd")
    for i, parent in ((0, None), (1, "parent")):
        k = lambda c, i=i, parent=parent: stage_key(c, c.curriculum.stages[i], parent)
        assert k(before) == k(off) != k(on)
    # the transferred stage takes its source's actor: its own algorithm cannot change the kind
    with pytest.raises(ConfigError, match=r"^curriculum.stages\[1\].algorithm.pf_mirror_odd: "):
        validate_train(cfg("+curriculum.stages.1.algorithm={pf_mirror_odd: true}"))
    # the FACN reads X_F: its stage follows its frozen PFACN's checkpoint, not this key
    assert formation_key_ignores("algorithm.pf_mirror_odd=true")
    previous = torch.get_num_threads()
    try:
        summary = run_curriculum(off, tmp_path / "a")
        source = summary["stages"][0]["checkpoint"]
        with pytest.raises(
            CheckpointError,
            match="has pf_mirror_odd=False, this stage's True: it does not transfer",
        ):
            train_stage(on, on.curriculum.stages[1], tmp_path / "t", Path(source))
        # the recipe's other PF options around it: TD3, the jump-start and the pull toward CLOS
        # with the lead, the course features, y_int and the anchored transfer
        odd = run_curriculum(cfg("algorithm.pf_mirror_odd=true", *RECIPE_LIKE), tmp_path / "b")
    finally:
        torch.set_num_threads(previous)
    obs = _observations(128, 4, 7)
    m = torch.tensor(pf_mirror(7))
    for st in odd["stages"]:
        assert torch.load(st["actor"], weights_only=True)["mirror_odd"] is True
        law = load_pf_guidance(st["actor"])
        torch.testing.assert_close(
            _act(law.actor, obs * m), -_act(law.actor, obs), rtol=0, atol=1e-6
        )


@pytest.mark.slow
def test_the_compiled_update_of_an_odd_actor_takes_the_eager_steps():
    """algorithm.compile=true with the odd actor (as the recipe trains it): the traced update's
    networks equal the eager one's, and the compiled actor stays odd."""
    from dataclasses import replace

    from tests.test_train import _assert_same_networks, _batch

    cfg = AlgorithmConfig(hidden=[32, 32])
    agents = []
    for compile_ in (False, True):
        torch.manual_seed(5)
        agents.append(
            ActorCriticAgent(
                replace(cfg, compile=compile_), 6, [-0.5], [0.5], cfg.pf_obs_scale, mirror_odd=True
            )
        )
    torch.manual_seed(6)
    batches = [_batch() for _ in range(4)]
    for ag in agents:
        for b in batches:
            ag.update(b)
    assert agents[0]._traced is None and not agents[1]._traced.fell_back
    _assert_same_networks(agents)
    obs = _observations(64, 5, 6)
    m = torch.tensor(pf_mirror(6))
    a = _act(agents[1].actor, obs)
    torch.testing.assert_close(_act(agents[1].actor, obs * m), -a, rtol=0, atol=1e-6)

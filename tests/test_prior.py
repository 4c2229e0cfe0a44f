"""The jump-start from a classical law (``algorithm.prior``, usv_marl/agents/prior.py)."""

import math

import pytest
import torch
from tensordict import TensorDict

from usv_marl.agents.actor_critic import ActorCriticAgent
from usv_marl.agents.prior import ObservationLaw, imitate
from usv_marl.config import AlgorithmConfig, GuidanceConfig
from usv_marl.geometry import PF_OBSERVATION, PathErrors
from usv_marl.guidance import make_guidance


def _observations(n: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    lo = torch.tensor([-math.pi, -0.5, -15.0, -1.5, -150.0, 0.0])
    hi = torch.tensor([math.pi, 0.5, 15.0, 1.5, 0.0, 1.6])
    return lo + (hi - lo) * torch.rand(n, 6, generator=g)


def test_the_law_reads_the_observation_by_name():
    obs = _observations(64, 0)
    got = ObservationLaw.named("clos", PF_OBSERVATION)(obs)
    e = PathErrors(**{k: obs[:, PF_OBSERVATION.index(k)] for k in PathErrors._fields})
    want, _ = make_guidance(GuidanceConfig(name="clos")).step(None, e, None, None, None, 0.05)
    assert got.shape == (64, 1)
    torch.testing.assert_close(got[:, 0], want)
    # columns in another order: the same commands
    perm = (4, 0, 2, 5, 1, 3)
    other = ObservationLaw.named("clos", tuple(PF_OBSERVATION[i] for i in perm))
    torch.testing.assert_close(other(obs[:, perm]), got)


def test_imitation_fits_the_actor_and_its_target_to_the_law():
    torch.manual_seed(0)
    agent = ActorCriticAgent(AlgorithmConfig(hidden=[64, 64]), 6, [-0.5], [0.5])
    law = ObservationLaw.named("clos", PF_OBSERVATION)
    test = _observations(512, 1)

    @torch.no_grad()
    def mse(params=None):
        td = TensorDict({"observation": test}, batch_size=[512])
        if params is None:
            out = agent.actor(td)["action"]
        else:
            with params.to_module(agent.loss.actor_network):
                out = agent.loss.actor_network(td)["action"]
        return float(((out - law(test)) ** 2).mean())

    before = mse()
    batches = iter(_observations(256, 2 + i) for i in range(400))
    imitate(agent, lambda: TensorDict({"observation": next(batches)}, batch_size=[256]), law, 400)
    assert mse() < 0.1 * before  # 0.446 -> 0.023 rad^2/s^2 here (AMD EPYC)
    # the target actor is the fitted actor (the critic's targets use it)
    assert mse(agent.loss.target_actor_network_params) == mse()


def test_the_critic_alone_learns_while_the_actor_stays():
    torch.manual_seed(0)
    agent = ActorCriticAgent(AlgorithmConfig(hidden=[32, 32]), 6, [-0.5], [0.5])
    obs = _observations(128, 3)
    batch = TensorDict(
        {
            "observation": obs,
            "action": torch.zeros(128, 1),
            ("next", "observation"): obs,
            ("next", "reward"): torch.ones(128, 1),
            ("next", "done"): torch.zeros(128, 1, dtype=torch.bool),
            ("next", "terminated"): torch.zeros(128, 1, dtype=torch.bool),
        },
        batch_size=[128],
    )
    actor0 = [p.clone() for p in agent.loss.actor_network_params.flatten_keys().values()]
    critic = agent.loss.value_network_params.flatten_keys().values()
    critic0 = [p.clone() for p in critic]
    target0 = [p.clone() for p in agent.loss.target_value_network_params.flatten_keys().values()]
    agent.update(batch, actor=False)
    actor1 = agent.loss.actor_network_params.flatten_keys().values()
    assert all(torch.equal(a, b) for a, b in zip(actor0, actor1, strict=True))
    assert not all(
        torch.equal(a, b)
        for a, b in zip(critic0, agent.loss.value_network_params.flatten_keys().values())
    )
    # the critic's target moves with it
    target1 = agent.loss.target_value_network_params.flatten_keys().values()
    assert not all(torch.equal(a, b) for a, b in zip(target0, target1, strict=True))


@pytest.mark.parametrize("average", [[], ["algorithm.actor_average_rate=0.01"]], ids=["", "avg"])
def test_a_stage_with_the_prior_starts_from_the_cloned_law(tmp_path, average):
    """A tiny pf_source stage end to end: the law acts for the first 400 frames, the actor is
    fitted to it, and (prior_critic_updates above the stage's updates) only the critic learns
    after that, so the stage's actor is the cloned law; with an actor average, the average
    starts at the cloned actor, so the handed-on average is the cloned law too."""
    from hydra import compose, initialize_config_dir

    from tests.conftest import CONF_DIR
    from usv_marl.agents.checkpoint import load_actor
    from usv_marl.train import run_curriculum

    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(
            "train",
            overrides=[
                "+experiment=pf_source",
                "algorithm.prior=clos",
                "algorithm.prior_frames=400",
                "algorithm.prior_fit_updates=1000",
                "algorithm.prior_critic_updates=1000",
                "algorithm.hidden=[64,64]",
                "algorithm.batch_size=64",
                "budget.num_envs=4",
                "budget.pf_frames=800",
                "budget.updates_per_step=1",
                "budget.checkpoint_every_frames=800",
                "live_eval.points=1",
                "live_eval.gif=false",
                "progress=false",
                "threads=1",
                f"runs_dir={tmp_path}/runs",
                *average,
            ],
        )
    previous = torch.get_num_threads()
    try:
        summary = run_curriculum(cfg, tmp_path / "out")
    finally:
        torch.set_num_threads(previous)
    actor, _ = load_actor(summary["stages"][0]["actor"], "path_following", 6)
    law = ObservationLaw.named("clos", PF_OBSERVATION)
    obs = _observations(512, 4)
    # where the collected episodes are: psi_e within +-45 deg, y_e within +-3 m
    obs[:, 0], obs[:, 2] = obs[:, 0] / 4.0, obs[:, 2] / 5.0
    with torch.no_grad():
        got = actor(TensorDict({"observation": obs}, batch_size=[512]))["action"]
    torch.manual_seed(1)
    untrained = ActorCriticAgent(AlgorithmConfig(hidden=[64, 64]), 6, [-0.5], [0.5])
    with torch.no_grad():
        raw = untrained.actor(TensorDict({"observation": obs}, batch_size=[512]))["action"]
    fitted, before = float(((got - law(obs)) ** 2).mean()), float(((raw - law(obs)) ** 2).mean())
    # measured (AMD EPYC): 0.046 against 0.396 rad^2/s^2 for seed 0, 0.032 for seed 3
    assert fitted < 0.25 * before, (fitted, before)


def test_a_transferred_stage_can_train_its_critic_alone_first(tmp_path):
    """With algorithm.transfer_critic_updates above the stage's updates, pf_target's actor is
    pf_source's, bit for bit, while its critic learns the target reward; without it the actor
    moves. The key enters the stage hash only when it is on."""
    from hydra import compose, initialize_config_dir

    from tests.conftest import CONF_DIR, tiny_pf_target
    from usv_marl.train import run_curriculum, stage_key

    def cfg(*ov):
        with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
            return compose(
                "train",
                overrides=[*tiny_pf_target(tmp_path, 400), *ov],
            )

    def nets(path):
        ag = torch.load(path, weights_only=True)["agent"]["loss"]
        return {k: v for k, v in ag.items() if "actor_network_params" in k and "target" not in k}, {
            k: v for k, v in ag.items() if "value_network_params" in k and "target" not in k
        }

    c0, c1 = cfg(), cfg("algorithm.transfer_critic_updates=1000")
    k = lambda c: stage_key(c, c.curriculum.stages[1], "parent")
    assert k(cfg("algorithm.transfer_critic_updates=0")) == k(c0) != k(c1)
    anchored = cfg("algorithm.transfer_actor_anchor=1")
    assert k(cfg("algorithm.transfer_actor_anchor=0")) == k(c0) != k(anchored)
    k0 = lambda c: stage_key(c, c.curriculum.stages[0], None)  # pf_source does not transfer
    assert k0(anchored) == k0(c0) == k0(c1)
    previous = torch.get_num_threads()
    try:
        plain = run_curriculum(c0, tmp_path / "a")["stages"]
        waiting = run_curriculum(c1, tmp_path / "b")["stages"]  # pf_source from the cache
    finally:
        torch.set_num_threads(previous)
    src_actor, src_critic = nets(waiting[0]["checkpoint"])
    actor, critic = nets(waiting[1]["checkpoint"])
    assert all(torch.equal(v, actor[n]) for n, v in src_actor.items())
    assert any(not torch.equal(v, critic[n]) for n, v in src_critic.items())
    moved, _ = nets(plain[1]["checkpoint"])
    assert any(not torch.equal(v, moved[n]) for n, v in src_actor.items())


def _transition_batch(n: int, seed: int) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    obs = _observations(n, seed)
    return TensorDict(
        {
            "observation": obs,
            "action": torch.rand(n, 1, generator=g) - 0.5,
            "next": TensorDict(
                {
                    "observation": _observations(n, seed + 1),
                    # a reward that pulls every action to the bound 0.5, far from the start
                    "reward": torch.rand(n, 1, generator=g),
                    "done": torch.zeros(n, 1, dtype=torch.bool),
                    "terminated": torch.zeros(n, 1, dtype=torch.bool),
                },
                [n],
            ),
        },
        [n],
    )


def _small_agent(seed: int) -> ActorCriticAgent:
    """A 32-32 PF agent with fast learning rates, its networks drawn from ``seed``."""
    torch.manual_seed(seed)
    return ActorCriticAgent(
        AlgorithmConfig(hidden=[32, 32], actor_lr=1e-2, critic_lr=1e-2), 6, [-0.5], [0.5]
    )


def test_an_anchored_actor_stays_near_its_source():
    """algorithm.transfer_actor_anchor: the same updates from the same start move an anchored
    actor's actions much less from the start's than an unanchored actor's, for every seed."""
    test = TensorDict({"observation": _observations(256, 99)}, [256])
    for seed in (0, 1, 2):
        gaps = []
        for weight in (0.0, 10.0):
            agent = _small_agent(seed)
            with torch.no_grad():
                start = agent.actor(test.clone())["action"]
            if weight:
                agent.anchor_to(weight)
            for k in range(200):
                agent.update(_transition_batch(64, 1000 * seed + k))
            with torch.no_grad():
                gaps.append(float(((agent.actor(test.clone())["action"] - start) ** 2).mean()))
        free, anchored = gaps
        assert anchored < 0.25 * free, (seed, free, anchored)


def test_the_pull_holds_the_actor_at_the_law_far_from_the_path():
    """algorithm.prior_pull: the same updates from the same start leave a pulled actor's actions
    far from the path (|y_e| >= 8 m, w >= 0.97) much nearer the law's than a free actor's, for
    every seed."""
    law = ObservationLaw.named("clos", PF_OBSERVATION)
    test = _observations(4096, 99)
    far = test[test[:, PF_OBSERVATION.index("y_e")].abs() >= 8.0]
    for seed in (0, 1, 2):
        gaps = []
        for weight in (0.0, 1.0):
            agent = _small_agent(seed)
            if weight:
                agent.pull_to(law, weight, 3.0)
            for k in range(200):
                agent.update(_transition_batch(64, 1000 * seed + k))
            with torch.no_grad():
                a = agent.actor(TensorDict({"observation": far}, [len(far)]))["action"]
            gaps.append(float(((a - law(far)) ** 2).mean()))
        free, pulled = gaps
        assert pulled < 0.25 * free, (seed, free, pulled)


def test_the_pull_weighs_the_gap_by_the_distance_from_the_path():
    """The pull's term is weight * mean(w ((a - law) / half)^2) with w = 1 - exp(-y_e^2 / (2
    width^2)): exactly nil on the path (the critic alone shapes the actor there), and the whole
    squared gap times 1 - exp(-2) at two widths off."""
    torch.manual_seed(0)
    agent = ActorCriticAgent(AlgorithmConfig(hidden=[32, 32]), 6, [-0.5], [0.5])
    law = ObservationLaw.named("clos", PF_OBSERVATION)
    agent.pull_to(law, 2.0, 3.0)
    obs = _observations(256, 5)
    col = PF_OBSERVATION.index("y_e")
    for y_e, w in ((0.0, 0.0), (6.0, 1 - math.exp(-2.0)), (-6.0, 1 - math.exp(-2.0))):
        o = obs.clone()
        o[:, col] = y_e
        (term,) = agent._behaviour_terms(TensorDict({"observation": o}, [256]))
        with torch.no_grad():
            a = agent.actor(TensorDict({"observation": o}, [256]))["action"]
        want = 2.0 * w * float((((a - law(o)) / 0.5) ** 2).mean())
        assert float(term.detach()) == pytest.approx(want, rel=1e-5, abs=0.0)


# a jump-start of 100 frames, 10 cloning and 10 critic-only updates (tiny_pf_target's stages)
SHORT_JUMP_START = (
    "algorithm.prior_frames=100",
    "algorithm.prior_fit_updates=10",
    "algorithm.prior_critic_updates=10",
)


def _record_laws(monkeypatch) -> tuple[list, list]:
    """Record the laws that the jump-start clones and that the pulls pull toward, as stages
    build them: (cloned, pulled), filled as a curriculum runs."""
    import usv_marl.agents.prior as prior_module

    cloned, pulled = [], []
    real_pull, real_imitate = ActorCriticAgent.pull_to, prior_module.imitate
    monkeypatch.setattr(
        ActorCriticAgent,
        "pull_to",
        lambda self, law, w, width: pulled.append(law) or real_pull(self, law, w, width),
    )
    monkeypatch.setattr(
        prior_module,
        "imitate",
        lambda agent, sample, law, steps: (
            cloned.append(law) or real_imitate(agent, sample, law, steps)
        ),
    )
    return cloned, pulled


def _run_short_jump_start(cfg, out) -> None:
    """run_curriculum(cfg, out), leaving torch's thread count as it found it."""
    from usv_marl.train import run_curriculum

    previous = torch.get_num_threads()
    try:
        run_curriculum(cfg, out)
    finally:
        torch.set_num_threads(previous)


def test_the_pull_runs_in_both_path_following_stages(tmp_path, monkeypatch):
    """algorithm.prior_pull pulls pf_source's actor (trained from scratch, after the
    jump-start) and pf_target's (transferred) toward the prior's law, with the configured
    weight and width; it enters the stage keys only when it is on."""
    from hydra import compose, initialize_config_dir

    from tests.conftest import CONF_DIR, tiny_pf_target
    from usv_marl.train import stage_key

    def cfg(*ov):
        with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
            return compose(
                "train",
                overrides=[*tiny_pf_target(tmp_path, 200), "algorithm.prior=clos", *ov],
            )

    off, on = cfg(), cfg("algorithm.prior_pull=0.5", "algorithm.prior_pull_width=2")
    for i, parent in ((0, None), (1, "parent")):
        k = lambda c, i=i, parent=parent: stage_key(c, c.curriculum.stages[i], parent)
        assert k(cfg("algorithm.prior_pull=0", "algorithm.prior_pull_width=2")) == k(off) != k(on)
    pulls = []
    real = ActorCriticAgent.pull_to
    monkeypatch.setattr(
        ActorCriticAgent,
        "pull_to",
        lambda self, law, w, width: (
            pulls.append((law.names, w, width)) or real(self, law, w, width)
        ),
    )
    _run_short_jump_start(
        cfg("algorithm.prior_pull=0.5", "algorithm.prior_pull_width=2", *SHORT_JUMP_START),
        tmp_path / "a",
    )
    assert pulls == [(PF_OBSERVATION, 0.5, 2.0)] * 2


@pytest.mark.parametrize(
    "key, value, gain, bad",
    [
        ("prior_k_chi", 0.6, "k_chi", ("-1", "must be null or > 0", "is the gain of")),
        (
            "prior_course_lead",
            0.75,
            "course_lead",
            ("-1", "must be null or >= 0", "is the lead of"),
        ),
    ],
)
def test_the_priors_gain_sets_the_law_of_the_jump_start_and_the_pull(
    tmp_path, monkeypatch, key, value, gain, bad
):
    """algorithm.prior_k_chi (the course gain) and algorithm.prior_course_lead (the course lead)
    set the law that both the jump-start and the pull use (the law with guidance.k_chi or
    guidance.course_lead set to it); null keeps the law's own and the stage keys; a bad value, or
    either without a prior, fails naming the key."""
    from hydra import compose, initialize_config_dir

    from tests.conftest import CONF_DIR, tiny_pf_target
    from usv_marl.config import ConfigError, validate_train
    from usv_marl.train import stage_key

    obs = _observations(64, 3)
    want = make_guidance(GuidanceConfig(name="clos", **{gain: value}))
    e = PathErrors(**{k: obs[:, PF_OBSERVATION.index(k)] for k in PathErrors._fields})
    r_d, _ = want.step(None, e, None, None, None, 0.05)
    got = ObservationLaw.named("clos", PF_OBSERVATION, **{gain: value})(obs)[:, 0]
    torch.testing.assert_close(got, r_d)
    assert not torch.allclose(got, ObservationLaw.named("clos", PF_OBSERVATION)(obs)[:, 0])

    def cfg(*ov):
        with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
            base = [*tiny_pf_target(tmp_path, 200), "algorithm.prior=clos"]
            return compose("train", overrides=[*base, "algorithm.prior_pull=0.5", *ov])

    k = lambda c: [stage_key(c, st, "parent") for st in c.curriculum.stages]
    assert k(cfg(f"algorithm.{key}=null")) == k(cfg())
    assert all(a != b for a, b in zip(k(cfg(f"algorithm.{key}={value}")), k(cfg()), strict=True))
    cloned, pulled = _record_laws(monkeypatch)
    _run_short_jump_start(cfg(f"algorithm.{key}={value}", *SHORT_JUMP_START), tmp_path / "a")
    assert len(cloned) == 1 and len(pulled) == 2  # pf_source's jump-start, both stages' pulls
    for law in cloned + pulled:
        torch.testing.assert_close(law(obs)[:, 0], r_d)
    out_of_range, range_msg, no_prior_msg = bad
    for v, prior, msg in ((out_of_range, "clos", range_msg), (str(value), None, no_prior_msg)):
        with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
            c = compose("train", overrides=[*tiny_pf_target(tmp_path, 200)])
        c.algorithm[key] = float(v)
        c.algorithm.prior = prior
        with pytest.raises(ConfigError, match=f"^algorithm.{key}: {msg}"):
            validate_train(c)


@pytest.mark.parametrize(
    "prior, pull_lead, clone_gains, pull_gains",
    [
        # the pull's lead replaces the jump-start law's and keeps its other gains; 0 is a lead
        (
            ("algorithm.prior_k_chi=0.6", "algorithm.prior_course_lead=0.75"),
            0.0,
            {"k_chi": 0.6, "course_lead": 0.75},
            {"k_chi": 0.6, "course_lead": 0.0},
        ),
    ],
)
def test_the_pull_can_lead_its_course_while_the_jump_start_clones_the_law(
    tmp_path, monkeypatch, prior, pull_lead, clone_gains, pull_gains
):
    """algorithm.prior_pull_course_lead: the jump-start clones the prior's law as it is, and the
    pulls of both stages pull toward that law with the pull's own lead (guidance.course_lead);
    it enters the stage keys whenever it is set, and a bad value, or one without a pull, fails
    naming the key."""
    from hydra import compose, initialize_config_dir

    from tests.conftest import CONF_DIR, tiny_pf_target
    from usv_marl.config import ConfigError, validate_train
    from usv_marl.train import stage_key

    def cfg(*ov):
        with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
            base = [*tiny_pf_target(tmp_path, 200), "algorithm.prior=clos", *prior]
            return compose("train", overrides=[*base, *ov])

    pull = ("algorithm.prior_pull=0.5", *SHORT_JUMP_START)
    k = lambda c: [stage_key(c, st, "parent") for st in c.curriculum.stages]
    assert k(cfg(*pull, "algorithm.prior_pull_course_lead=null")) == k(cfg(*pull))
    led = cfg(*pull, f"algorithm.prior_pull_course_lead={pull_lead}")
    assert all(a != b for a, b in zip(k(led), k(cfg(*pull)), strict=True))
    cloned, pulled = _record_laws(monkeypatch)
    _run_short_jump_start(led, tmp_path / "a")
    obs = _observations(64, 4)
    obs[:, PF_OBSERVATION.index("psi_e_dot")] = 0.3  # turning: the lead changes the command
    want_clone = ObservationLaw.named("clos", PF_OBSERVATION, **clone_gains)(obs)
    want_pull = ObservationLaw.named("clos", PF_OBSERVATION, **pull_gains)(obs)
    assert not torch.allclose(want_clone, want_pull)
    assert len(cloned) == 1 and len(pulled) == 2
    torch.testing.assert_close(cloned[0](obs), want_clone)
    for law in pulled:
        torch.testing.assert_close(law(obs), want_pull)
    for ov, msg in (
        (("algorithm.prior_pull_course_lead=0.75",), "is the lead of the pull's law"),
        ((*pull, "algorithm.prior_pull_course_lead=-1"), "must be null or >= 0 s"),
    ):
        with pytest.raises(ConfigError, match=f"^algorithm.prior_pull_course_lead: {msg}"):
            validate_train(cfg(*ov))

"""The PFACN's optional seventh input y_int (env.pf_integral): a banded, leaky integral of
y_e, kept by the task (``FleetTask``) for training, the envs and the evaluation alike."""

import math

import pytest
import torch

from usv_marl.agents.actor_guidance import ActorGuidance, ActorHeading, load_pf_guidance
from usv_marl.agents.checkpoint import CheckpointError, actor_payload, atomic_save, load_actor
from usv_marl.envs.fleet import FleetConfig, FleetTask
from usv_marl.geometry import (
    PF_INTEGRAL_BAND,
    PF_INTEGRAL_LEAK,
    PathErrors,
    pf_integral_rate,
    pf_integral_step,
)


def test_integral_of_a_constant_offset_is_the_analytic_one():
    """Constant y_e: y_int_k = T g (1 - (1 - dt/T)^k), g = y_e exp(-(y_e/b)^2 / 2) (Euler of
    y_int_dot = g - y_int / T), so y_int -> T g; beyond the band it hardly moves."""
    T, b, dt = PF_INTEGRAL_LEAK, PF_INTEGRAL_BAND, 0.05
    y_e = torch.tensor([-5.0, -1.0, -0.3, 0.0, 0.3, 1.0, 5.0], dtype=torch.float64)
    g = y_e * torch.exp(-0.5 * (y_e / b) ** 2)
    y = torch.zeros_like(y_e)
    for _ in range(400):  # 20 s
        y = pf_integral_step(y, y_e, dt)
    torch.testing.assert_close(y, T * g * (1 - (1 - dt / T) ** 400))
    assert y[3] == 0 and torch.equal(y, -y.flip(0))  # odd in y_e, zero on the path
    # 0.3 m integrates, 5 m (approach) does not
    assert abs(float(y[4])) > 3.5 and abs(float(y[6])) < 0.01
    # the fixed point
    torch.testing.assert_close(pf_integral_rate(y_e, T * g), torch.zeros_like(y_e))


def _pf_task(integral: bool, E=4):
    """Episodes that start within 1.5 m of the path, where the band integrates."""
    cfg = FleetConfig(
        task="path_following",
        num_followers=0,
        pf_integral=integral,
        initial_y_e=0.0,
        random_y_e=(-1.5, 1.5),
        random_psi_deg=(-45.0, 45.0),
        random_speed=(0.5, 1.5),
        max_steps=50,
    )
    return FleetTask(cfg, num_envs=E)


def test_env_appends_y_int_and_advances_it_from_the_observed_y_e():
    a, b = _pf_task(True), _pf_task(False)
    oa, ob = a.reset(seed=3), b.reset(seed=3)
    assert a.obs_dims[0] == 7 and b.obs_dims[0] == 6 and oa.obs_pf.shape[-1] == 7
    assert torch.all(oa.obs_pf[..., 6] == 0)  # y_int = 0 at reset
    y_int = oa.obs_pf[..., 6]
    g = torch.Generator().manual_seed(0)
    for _ in range(40):
        act = (torch.rand(4, 1, generator=g) - 0.5) * 0.8
        oa, ob = a.step(act), b.step(act)
        # the first six inputs are the letter's X_PF, unchanged by the flag
        torch.testing.assert_close(oa.obs_pf[..., :6], ob.obs_pf)
        # y_int_k+1 = y_int_k + dt y_int_dot(y_e_k+1, y_int_k)
        y_int = pf_integral_step(y_int, oa.obs_pf[..., 2], a.dt)
        torch.testing.assert_close(oa.obs_pf[..., 6], y_int)
    assert y_int.abs().min() > 1e-2  # every episode integrated something
    # a masked reset zeroes y_int of those episodes only
    m = torch.tensor([True, False, False, True])
    o = a.reset(mask=m)
    assert torch.all(o.obs_pf[m, :, 6] == 0) and torch.equal(o.obs_pf[~m, :, 6], y_int[~m])


class _Recorder(torch.nn.Module):
    """An 'actor' that records its inputs and commands r_d = -0.05 y_e."""

    def __init__(self):
        super().__init__()
        self.seen = []

    def forward(self, td):
        self.seen.append(td["observation"].clone())
        return td.set("action", (-0.05 * td["observation"][..., 2:3]).clamp(-0.5, 0.5))


def test_evaluation_gives_an_integral_pfacn_the_tasks_y_int():
    """simulate_pf runs the task with y_int when the PFACN reads it, and the actor's seventh
    input is the task's y_int: 0 at the start, then y_int_k+1 = y_int_k + dt y_int_dot(y_e_k+1,
    y_int_k), from the y_e the run records; a law without it keeps the letter's six inputs."""
    from usv_marl.config import ControllerConfig, SimConfig, VesselConfig
    from usv_marl.rollout import Plant, simulate_pf

    plant = Plant(VesselConfig(), ControllerConfig(), SimConfig())
    pose = (torch.tensor([0.0, 0.0]), torch.tensor([-1.2, 0.8]), 0.0)  # within the band
    rec = _Recorder()
    s = simulate_pf(
        plant, ActorGuidance(rec, integral=True), (0.0, 0.0), (100.0, 0.0), pose, 1.0, 2.0
    )
    got = torch.stack([o[..., 6] for o in rec.seen])  # (T, 2)
    y_int = torch.zeros(2, dtype=torch.float64)
    want = [y_int]
    for y_e in torch.as_tensor(s["y_e"][1:]):
        y_int = pf_integral_step(y_int, y_e, 0.05)
        want.append(y_int)
    torch.testing.assert_close(got.double(), torch.stack(want), atol=1e-5, rtol=1e-4)
    assert got[-1].abs().min() > 1e-2
    rec6 = _Recorder()
    simulate_pf(plant, ActorGuidance(rec6), (0.0, 0.0), (100.0, 0.0), pose, 1.0, 0.1)
    assert rec6.seen[0].shape[-1] == 6
    z = torch.zeros(1)
    with pytest.raises(ValueError, match="reads y_int"):
        ActorGuidance(rec, integral=True)(PathErrors(z, z, z, z, z, z), None, z, None, 0.05)


def test_formation_heading_gets_each_vehicles_y_int():
    seen = []

    class Heading(ActorHeading):
        def __call__(self, e, y_int=None):
            seen.append((e.y_e.clone(), y_int.clone()))
            return (-0.05 * e.y_e).clamp(-0.5, 0.5)

    cfg = FleetConfig(
        task="formation", num_followers=2, heading_policy=Heading(None, integral=True), max_steps=30
    )
    task = FleetTask(cfg, num_envs=1)
    assert task.obs_dims == (6, 2)  # the formation task's own observations do not change
    task.reset(seed=0)
    for _ in range(20):
        task.step(torch.ones(1, 3))
    y_int = None
    for y_e, got in seen:  # y_int_0 = 0, y_int_k = y_int_k-1 + dt y_int_dot(y_e_k, y_int_k-1)
        y_int = torch.zeros_like(got) if y_int is None else pf_integral_step(y_int, y_e, task.dt)
        torch.testing.assert_close(got, y_int)
    assert seen[-1][1].abs().max() > 0


def test_checkpoint_with_y_int_loads_as_integral_guidance(tmp_path):
    from usv_marl.agents.actor_critic import ActorCriticAgent
    from usv_marl.config import AlgorithmConfig

    cfg = AlgorithmConfig(hidden=[16, 16])
    scale = list(cfg.pf_obs_scale) + [cfg.pf_int_scale]
    ag = ActorCriticAgent(cfg, 7, [-0.5], [0.5], scale)
    p = atomic_save(actor_payload(ag, "path_following", 7, scale), tmp_path / "a7.pt")
    g = load_pf_guidance(p)
    assert g.integral
    g.reset((1,), "cpu", torch.float32)
    z = torch.zeros(1)
    r = g(PathErrors(z, z + 2.0, z, z, z, z), None, z, None, 0.05, z)
    assert r.shape == (1,) and math.isfinite(float(r))
    with pytest.raises(CheckpointError, match="observations of size 7, this task gives 6$"):
        load_actor(p, "path_following", 6)
    with pytest.raises(CheckpointError, match="observations of size 7, this task gives 2 or 6"):
        load_actor(p, "path_following", (2, 6))
    # an actor of the letter's X_PF (six inputs) loads without the integral; the shipped policy
    # (the guided recipe, env.pf_integral) reads y_int as its seventh
    ag6 = ActorCriticAgent(cfg, 6, [-0.5], [0.5], list(cfg.pf_obs_scale))
    p6 = atomic_save(
        actor_payload(ag6, "path_following", 6, list(cfg.pf_obs_scale)), tmp_path / "a6.pt"
    )
    assert not load_pf_guidance(p6).integral
    assert load_pf_guidance().integral


def test_integral_stage_key_and_config():
    from hydra import compose, initialize_config_dir

    from tests.conftest import CONF_DIR
    from usv_marl.config import ConfigError, validate_train
    from usv_marl.train import stage_key

    def cfg(*ov):
        with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
            return compose("train", overrides=["+experiment=pf_source", *ov])

    def key(*ov):
        c = cfg(*ov)
        return stage_key(c, c.curriculum.stages[0], None)

    off = key()
    assert key("algorithm.pf_int_scale=2.0") == off  # unused without y_int: caches stay valid
    on = key("env.pf_integral=true")
    assert on != off and key("env.pf_integral=true", "algorithm.pf_int_scale=2.0") != on
    with pytest.raises(ConfigError, match="algorithm.pf_int_scale"):
        validate_train(cfg("algorithm.pf_int_scale=0"))

    # the formation stage, from a given parent: its frozen PFACN's inputs follow the checkpoint
    def formation_key(*ov):
        with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
            c = compose("train", overrides=["+experiment=formation", *ov])
        return stage_key(c, c.curriculum.stages[2], "parent")

    assert formation_key("env.pf_integral=true", "algorithm.pf_int_scale=2.0") == formation_key()


def test_integral_actor_in_training_env_shapes():
    """A 7-input actor drives the TorchRL env made by the training helpers."""
    from hydra import compose, initialize_config_dir

    from tests.conftest import CONF_DIR
    from usv_marl.agents.actor_critic import ActorCriticAgent
    from usv_marl.config import register_configs
    from usv_marl.episodes import make_train_env

    register_configs()
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        c = compose(
            "train",
            overrides=["+experiment=pf_source", "env.pf_integral=true", "budget.num_envs=3"],
        )
    st = c.curriculum.stages[0]
    env = make_train_env(c, st.task, st.reward, 0)
    assert env.full_observation_spec["leader", "observation"].shape[-1] == 7
    ag = ActorCriticAgent(
        c.algorithm, 7, [-0.5], [0.5], list(c.algorithm.pf_obs_scale) + [c.algorithm.pf_int_scale]
    )
    td = env.reset()
    td["leader"] = ag.actor(td["leader"])
    td = env.step(td)
    obs = td["next", "leader", "observation"]
    assert obs.shape == (3, 1, 7)
    torch.testing.assert_close(
        obs[..., 6], pf_integral_step(torch.zeros(3, 1), obs[..., 2], env.task.dt)
    )


def test_integral_actor_evaluates_and_steers_the_formation():
    """A 7-input PFACN runs through the evaluation (ActorGuidance) and, as ActorHeading,
    as the formation task's heading policy; a wrong input size would raise."""
    from hydra import compose, initialize_config_dir

    from tests.conftest import CONF_DIR
    from usv_marl.agents.actor_critic import ActorCriticAgent
    from usv_marl.live_eval import PFLiveEval

    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        c = compose(
            "train",
            overrides=["+experiment=pf_source", "env.pf_integral=true", "scenario.duration=5"],
        )
    ag = ActorCriticAgent(
        c.algorithm, 7, [-0.5], [0.5], list(c.algorithm.pf_obs_scale) + [c.algorithm.pf_int_scale]
    )
    m = PFLiveEval(c)(ag.actor)
    assert math.isfinite(m["cross_track_rmse"]) and len(m["_series"]["t"]) == 100
    rec = _Recorder()
    heading = ActorHeading(rec, integral=True)
    cfg = FleetConfig(
        task="formation", num_followers=2, heading_policy=heading, max_steps=30, initial_y_e=0.5
    )
    task = FleetTask(cfg, num_envs=1)
    task.reset(seed=0)
    for _ in range(10):
        task.step(torch.ones(1, 3))
    assert rec.seen[0].shape == (1, 3, 7) and torch.all(rec.seen[0][..., 6] == 0)
    for prev, cur in zip(rec.seen, rec.seen[1:]):  # each vehicle's y_int follows its own y_e
        torch.testing.assert_close(
            cur[..., 6], pf_integral_step(prev[..., 6], cur[..., 2], task.dt)
        )
    assert rec.seen[-1][..., 6].abs().min() > 1e-3


def test_env_state_saved_before_y_int_still_loads():
    a = _pf_task(True)
    a.reset(seed=1)
    for _ in range(5):
        a.step(torch.full((4, 1), 0.1))
    d = a.state_dict()
    b = _pf_task(True)
    b.load_state_dict(d)
    torch.testing.assert_close(b.carry.y_int, a.carry.y_int)  # round trip
    del d["carry"]["y_int"]  # a state saved before the field existed
    c = _pf_task(True)
    c.load_state_dict(d)
    assert torch.all(c.carry.y_int == 0) and torch.equal(c.carry.steps, a.carry.steps)
    del d["carry"]["steps"]
    with pytest.raises(ValueError, match="lacks \\['steps'\\] of Carry"):
        _pf_task(True).load_state_dict(d)

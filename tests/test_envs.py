"""Tests of the PettingZoo and TorchRL environments (issue 3)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from usv_marl.envs import UsvFleetEnv, default_followers, save_gif, usv_fleet_v0
from usv_marl.rewards import PF_REWARD_BASIS, PF_REWARD_PARTS

DT = 0.05


def _rand_actions(env, steps, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(steps):
        out.append(
            {
                a: rng.uniform(env.action_space(a).low, env.action_space(a).high).astype(np.float32)
                for a in env.possible_agents
            }
        )
    return out


# ---------------------------------------------------------------------------- API
@pytest.mark.parametrize("task", ["path_following", "formation"])
@pytest.mark.parametrize("n", [1, 2, 4])
def test_parallel_api(task, n):
    from pettingzoo.test import parallel_api_test

    env = usv_fleet_v0.parallel_env(task=task, num_followers=n, max_steps=40)
    parallel_api_test(env, num_cycles=50)
    assert env.possible_agents == ["leader_0"] + [f"follower_{i}" for i in range(n)]
    o, _ = env.reset(seed=0)
    dims = {a: o[a].shape for a in env.possible_agents}
    assert dims["leader_0"] == (6,)
    assert dims["follower_0"] == ((2,) if task == "formation" else (6,))


def test_default_follower_pattern():
    assert default_followers(2) == [
        {"offset": 10.0, "alpha_d_deg": 90.0, "start_along": 10.0},
        {"offset": -10.0, "alpha_d_deg": -90.0, "start_along": -10.0},
    ]
    f4 = default_followers(4)
    assert [f["offset"] for f in f4] == [10.0, -10.0, 20.0, -20.0]


def test_initial_geometry_and_info():
    env = usv_fleet_v0.parallel_env(task="formation")
    obs, info = env.reset(seed=0)
    # follower_0 10 m ahead, 10 m to starboard: bearing 45 deg, slot at 90 deg -> alpha_e = +45 deg (ahead)
    assert obs["follower_0"][0] == pytest.approx(math.radians(45.0), abs=1e-5)
    assert obs["follower_1"][0] == pytest.approx(-math.radians(45.0), abs=1e-5)
    assert info["follower_0"]["alpha_e"] == pytest.approx(45.0, abs=1e-4)
    # the info keys, then the parts of each agent's own reward and, path following, their
    # unit-weight basis (docs/envs.md, Infos)
    keys = ["y_e", "alpha_e", "tau_u", "tau_r", "t", "r_d"]
    assert list(info["leader_0"]) == [*keys, *PF_REWARD_PARTS, *PF_REWARD_BASIS]
    assert list(info["follower_0"])[len(keys) :] == ["r_alpha", "alpha_dot_penalty"]
    assert info["leader_0"]["r_d"] == 0.0
    _, _, _, _, info = env.step({a: np.ones(1, np.float32) for a in env.agents})
    assert info["leader_0"]["t"] == pytest.approx(DT)
    assert abs(info["leader_0"]["tau_u"]) > 0


def test_truncation_at_max_steps_default_600():
    env = usv_fleet_v0.parallel_env(task="path_following", num_followers=1)
    assert env.cfg.max_steps == 600 and env.task.dt == DT
    env = usv_fleet_v0.parallel_env(task="path_following", num_followers=1, max_steps=5)
    env.reset(seed=0)
    for _k in range(5):
        _, _, term, trunc, _ = env.step({a: np.zeros(1, np.float32) for a in env.agents})
    assert all(trunc.values()) and not any(term.values()) and env.agents == []


def test_termination_corridor_and_end():
    # corridor: start 3 m off the path with a 2 m corridor -> terminated at the first step
    env = usv_fleet_v0.parallel_env(
        task="path_following", num_followers=1, initial_y_e=3.0, corridor=2.0
    )
    env.reset(seed=0)
    _, _, term, trunc, _ = env.step({a: np.zeros(1, np.float32) for a in env.agents})
    assert all(term.values()) and not any(trunc.values()) and env.agents == []
    # end point: a 0.5 m path at 1 m/s initial speed -> x_e > 0 within a few steps
    env = usv_fleet_v0.parallel_env(
        task="path_following", num_followers=0, path_end=(0.5, 0.0), initial_y_e=0.0, initial_u=1.0
    )
    env.reset(seed=0)
    for k in range(40):
        _, _, term, _, _ = env.step({"leader_0": np.zeros(1, np.float32)})
        if term["leader_0"]:
            break
    assert term["leader_0"] and 5 <= k < 40


# ------------------------------------------------------------------- determinism
def _episode(env, actions, seed):
    obs, _ = env.reset(seed=seed)
    hist = [obs]
    for a in actions:
        if not env.agents:
            break
        o, r, te, tr, _ = env.step({k: a[k] for k in env.agents})
        hist.append((o, r, te, tr))
    return hist


def _same(h1, h2):
    assert len(h1) == len(h2)
    for x, y in zip(h1, h2):
        if isinstance(x, dict):
            x, y = (x,), (y,)
        for dx, dy in zip(x, y):
            assert dx.keys() == dy.keys()
            for k in dx:
                np.testing.assert_array_equal(np.asarray(dx[k]), np.asarray(dy[k]))


def test_same_seed_same_episode_with_randomisation():
    kw = dict(
        task="formation",
        num_followers=2,
        max_steps=120,
        random_speed=(0.5, 1.5),
        random_y_e=(-3, 3),
        random_psi_deg=(-20, 20),
        random_path_angle_deg=(-180, 180),
        random_time_offset=(0, 100),
    )
    e1, e2 = usv_fleet_v0.parallel_env(**kw), usv_fleet_v0.parallel_env(**kw)
    acts = _rand_actions(e1, 120)
    h1, h2 = _episode(e1, acts, 7), _episode(e2, acts, 7)
    assert len(h1) == 121
    _same(h1, h2)
    o3, _ = e1.reset(seed=8)
    assert not np.allclose(o3["leader_0"], h1[0]["leader_0"])


def test_randomisation_off_by_default():
    env = usv_fleet_v0.parallel_env(task="path_following")
    o1, _ = env.reset(seed=1)
    o2, _ = env.reset(seed=2)
    for a in o1:
        np.testing.assert_array_equal(o1[a], o2[a])
    assert o1["leader_0"][2] == pytest.approx(-10.0)  # default initial cross-track offset


def test_random_path_length_sets_initial_along_track_error():
    """x_e is measured from the path's end point (Fig. 2): a path of length L starts at x_e = -L,
    whatever the path angle, and every L lies in the drawn range."""
    env = UsvFleetEnv(
        task="path_following",
        num_followers=0,
        num_envs=64,
        initial_y_e=0.0,
        seed=3,
        random_path_length=(50.0, 150.0),
        random_path_angle_deg=(-180.0, 180.0),
    )
    td = env.reset()
    L = (env.task.scen.end - env.task.scen.start).norm(dim=-1)[:, 0]
    assert float(L.min()) >= 50.0 and float(L.max()) <= 150.0 and float(L.max() - L.min()) > 50.0
    # X_PF = [psi_e, psi_e_dot, y_e, y_e_dot, x_e, x_e_dot]
    x_e = td["leader", "observation"][:, 0, 4]
    torch.testing.assert_close(x_e, -L.to(x_e.dtype), atol=1e-3, rtol=0)


# ---------------------------------------------------------------- agents leaving
def test_fault_follower_leaves_mid_episode():
    env = usv_fleet_v0.parallel_env(
        task="formation", num_followers=3, max_steps=60, faults=[{"agent": "follower_1", "t": 1.0}]
    )
    env.reset(seed=0)
    seen = None
    for k in range(60):
        acts = {a: np.ones(1, np.float32) for a in env.agents}
        _, rew, term, trunc, _ = env.step(acts)
        if term.get("follower_1"):
            seen = k
            assert not any(term[a] for a in term if a != "follower_1")
        if seen is not None and k > seen:
            assert "follower_1" not in env.agents and "follower_1" not in rew
            assert "follower_0" in rew and "follower_2" in rew
    assert seen == 20  # t = 1.0 s before the 21st step
    assert all(trunc.values()) and env.agents == []


def test_remove_agent_and_wrapper_with_mask():
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper

    env = usv_fleet_v0.parallel_env(task="path_following", num_followers=2, max_steps=30)
    env.reset(seed=0)
    env.step({a: np.zeros(1, np.float32) for a in env.agents})
    env.remove_agent("follower_0")
    _, _, term, _, _ = env.step({a: np.zeros(1, np.float32) for a in env.agents})
    assert term["follower_0"] and not term["leader_0"] and not term["follower_1"]
    assert env.agents == ["leader_0", "follower_1"]
    env.step({a: np.zeros(1, np.float32) for a in env.agents})
    with pytest.raises(ValueError, match="not active"):
        env.remove_agent("follower_0")
    with pytest.raises(ValueError, match="known: leader_0, follower_0, follower_1"):
        env.remove_agent("follower_9")
    # via TorchRL's wrapper (needs use_mask=True, done_on_any=False, see docs/envs.md)
    w = PettingZooWrapper(
        usv_fleet_v0.parallel_env(
            task="formation",
            num_followers=2,
            max_steps=30,
            faults=[{"agent": "follower_0", "t": 0.5}],
        ),
        use_mask=True,
        done_on_any=False,
    )
    td = w.rollout(40, break_when_any_done=True)
    mask = td["follower", "mask"]
    assert mask[0].all() and not mask[-1, 0] and mask[-1, 1]


def test_torchrl_remove_agent():
    env = UsvFleetEnv(num_envs=3, task="formation", num_followers=2, max_steps=30)
    td = env.reset()
    td = env.rand_step(td)
    env.remove_agent("follower_1", env_mask=torch.tensor([True, False, False]))
    td = env.step(env.rand_action(td.get("next").clone()))
    d = td["next", "follower", "done"][..., 0]
    assert d.tolist() == [[False, True], [False, False], [False, False]]
    assert td["next", "follower", "reward"][0, 1, 0] == 0.0
    with pytest.raises(ValueError, match="leader cannot leave"):
        env.remove_agent("leader_0")


# ----------------------------------------------------------------------- rewards
def _one_step(task, action, **kw):
    env = usv_fleet_v0.parallel_env(task=task, sim={"dtype": "float64"}, **kw)
    env.reset(seed=0)
    acts = {a: np.full(1, action, np.float32) for a in env.agents}
    return env.step(acts), env


@pytest.mark.parametrize("lx,ly,c", [(1.0, 1.0, 0.0), (0.5, 1.5, 0.02)])
def test_r_pf_near_branch(lx, ly, c):
    (obs, rew, _, _, _), _env = _one_step(
        "path_following", 0.3, num_followers=1, initial_y_e=0.5, lambda_x=lx, lambda_y=ly, c=c
    )
    psi_e, _, y_e, _, x_e, _ = (float(v) for v in obs["leader_0"])
    assert abs(math.degrees(psi_e)) < 90
    r_d_dot = (0.3 - 0.0) / DT  # r_d_prev is 0 after reset
    expect = lx * math.exp(-0.001 * x_e**2) + ly * math.exp(-0.5 * y_e**2) - c * r_d_dot**2
    assert rew["leader_0"] == pytest.approx(expect, abs=1e-5)
    if c > 0:
        assert c * r_d_dot**2 == pytest.approx(0.72)  # the rate penalty is really there


def test_r_pf_far_branch():
    (obs, rew, _, _, _), _ = _one_step(
        "path_following",
        0.1,
        num_followers=1,
        initial_psi_deg=150.0,
        c=0.02,
        lambda_x=0.5,
        lambda_y=1.5,
    )
    psi_deg = abs(math.degrees(float(obs["leader_0"][0])))
    assert psi_deg >= 90
    assert rew["leader_0"] == pytest.approx(-math.exp(0.1 * (psi_deg - 180.0)), abs=1e-5)


@pytest.mark.parametrize("alpha_deg", [1.5, 0.5])
def test_r_f_both_branches(alpha_deg):
    along = 10.0 * math.tan(math.radians(alpha_deg))  # bearing from the leader = 90 - alpha_deg
    fol = [{"offset": 10.0, "alpha_d_deg": 90.0, "start_along": along}]
    (obs, rew, _, _, _), _ = _one_step(
        "formation",
        1.0,
        num_followers=1,
        followers=fol,
        disturbance=False,
        uncertainty=False,
        initial_u=1.0,
        speed=0.3,
    )  # leader slows down: alpha_e_dot != 0
    a = math.degrees(float(obs["follower_0"][0]))
    a_dot = math.degrees(float(obs["follower_0"][1]))
    assert a == pytest.approx(alpha_deg, abs=0.05)
    if abs(a) >= 1.0:
        expect = math.exp(-0.5 * a * a)
    else:
        expect = math.exp(-0.5 * a * a) - 0.2 * abs(a_dot)
        assert abs(a_dot) > 0
    assert rew["follower_0"] == pytest.approx(expect, abs=1e-5)


# ---------------------------------------------------------------- formation roles
def test_formation_leader_scripted_and_speed_burst():
    kw = dict(task="formation", num_followers=1, max_steps=40)
    e1, e2 = usv_fleet_v0.parallel_env(**kw), usv_fleet_v0.parallel_env(**kw)
    h = []
    for env, lead in ((e1, 0.0), (e2, 2.0)):
        env.reset(seed=0)
        for _ in range(40):
            _o, *_ = env.step(
                {"leader_0": np.full(1, lead, np.float32), "follower_0": np.ones(1, np.float32)}
            )
        h.append(env.state())
    np.testing.assert_array_equal(h[0], h[1])  # leader's action ignored
    e3 = usv_fleet_v0.parallel_env(leader_controlled=True, **kw)
    e3.reset(seed=0)
    for _ in range(40):
        e3.step({"leader_0": np.zeros(1, np.float32), "follower_0": np.ones(1, np.float32)})
    assert e3.state()[0, 3] < 0.2 < h[0][0, 3]  # leader obeys u_d = 0 when controlled
    e4 = usv_fleet_v0.parallel_env(speed_burst={"start": 0.0, "end": 5.0, "speed": 2.0}, **kw)
    e4.reset(seed=0)
    for _ in range(40):
        e4.step({a: np.ones(1, np.float32) for a in e4.agents})
    assert e4.state()[0, 3] > h[0][0, 3] + 0.1


def test_callable_heading_policy():
    calls = []

    def policy(errors):
        calls.append(errors.y_e.shape)
        return (-0.1 * errors.y_e).clamp(-0.5, 0.5)

    env = usv_fleet_v0.parallel_env(
        task="formation", num_followers=2, heading_policy=policy, max_steps=10
    )
    env.reset(seed=0)
    for _ in range(10):
        env.step({a: np.ones(1, np.float32) for a in env.agents})
    assert calls and calls[0] == (1, 3)


# -------------------------------------------------------------------- bad inputs
def test_bad_inputs():
    with pytest.raises(ValueError, match="known: path_following, formation"):
        usv_fleet_v0.parallel_env(task="swim")
    with pytest.raises(TypeError, match="unknown option"):
        usv_fleet_v0.parallel_env(taks="formation")
    with pytest.raises(ValueError, match="known: los"):
        usv_fleet_v0.parallel_env(task="formation", heading_policy="magic")
    env = usv_fleet_v0.parallel_env(task="path_following", num_followers=1)
    env.reset(seed=0)
    ok = {a: np.zeros(1, np.float32) for a in env.agents}
    with pytest.raises(ValueError, match="follower_0"):
        env.step(ok | {"follower_0": np.array([0.9], np.float32)})
    with pytest.raises(ValueError, match="leader_0"):
        env.step(ok | {"leader_0": np.array([np.nan], np.float32)})
    with pytest.raises(ValueError, match="follower_0.*shape"):
        env.step(ok | {"follower_0": np.zeros(2, np.float32)})
    with pytest.raises(ValueError, match="known: leader_0, follower_0"):
        env.step(ok | {"ghost": np.zeros(1, np.float32)})
    with pytest.raises(ValueError, match="missing action for agent 'follower_0'"):
        env.step({"leader_0": np.zeros(1, np.float32)})
    with pytest.raises(ValueError, match="known: leader_0, follower_0"):
        env.observation_space("follower_3")
    clip = usv_fleet_v0.parallel_env(
        task="path_following",
        num_followers=1,
        action_out_of_bounds="clip",
        sim={"dtype": "float64"},
    )
    ref = usv_fleet_v0.parallel_env(
        task="path_following", num_followers=1, sim={"dtype": "float64"}
    )
    clip.reset(seed=0), ref.reset(seed=0)
    o1, *_ = clip.step({"leader_0": np.array([9.0]), "follower_0": np.array([-9.0])})
    o2, *_ = ref.step({"leader_0": np.array([0.5]), "follower_0": np.array([-0.5])})
    np.testing.assert_array_equal(o1["leader_0"], o2["leader_0"])
    tenv = UsvFleetEnv(num_envs=2, task="path_following", num_followers=1)
    td = tenv.reset()
    td["follower", "action"] = torch.full((2, 1, 1), 3.0)
    td["leader", "action"] = torch.zeros(2, 1, 1)
    with pytest.raises(ValueError, match="follower_0"):
        tenv.step(td)


# ------------------------------------------------------------------------ torchrl
@pytest.mark.parametrize("task", ["path_following", "formation"])
@pytest.mark.parametrize("n", [0, 2])
def test_check_env_specs(task, n):
    from torchrl.envs.utils import check_env_specs

    env = UsvFleetEnv(num_envs=4, task=task, num_followers=n, max_steps=15)
    check_env_specs(env)
    td = env.rollout(40, break_when_any_done=False)  # auto-resets after truncation
    assert td.batch_size == (4, 40)
    assert td["next", "leader", "reward"].shape == (4, 40, 1, 1)


def test_keys_match_pettingzoo_wrapper():
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper

    for task in ("path_following", "formation"):
        w = PettingZooWrapper(usv_fleet_v0.parallel_env(task=task, num_followers=2))
        e = UsvFleetEnv(num_envs=1, task=task, num_followers=2)
        for a, b in (
            (w.full_observation_spec, e.full_observation_spec),
            (w.full_action_spec, e.full_action_spec),
            (w.full_reward_spec, e.full_reward_spec),
            (w.full_done_spec, e.full_done_spec),
        ):
            ka = sorted(a.keys(True, True), key=str)
            kb = sorted(b.keys(True, True), key=str)
            assert ka == kb
            for k in ka:
                assert (1, *a[k].shape) == tuple(b[k].shape), k
                assert a[k].dtype == b[k].dtype, k


def test_partial_reset():
    env = UsvFleetEnv(num_envs=3, task="path_following", num_followers=1, max_steps=100)
    td = env.reset()
    for _ in range(5):
        td = env.rand_step(td)
        td = td.get("next").clone()
    obs_before = td["leader", "observation"].clone()
    r = td.clone()  # as step_and_maybe_reset passes it: current data + "_reset"
    r["_reset"] = torch.tensor([[False], [True], [False]])
    out = env.reset(r)
    o = out["leader", "observation"]
    assert torch.equal(o[0], obs_before[0]) and torch.equal(o[2], obs_before[2])
    assert not torch.equal(o[1], obs_before[1])
    assert o[1, 0, 2] == pytest.approx(-10.0)  # back at the start
    assert float(env.task.core.t[1, 0]) == 0.0 and float(env.task.core.t[0, 0]) == pytest.approx(
        5 * DT
    )


def _assert_same_td(a, b, where):
    ka = sorted(a.keys(True, True), key=str)
    kb = sorted(b.keys(True, True), key=str)
    assert ka == kb, where
    for k in ka:
        assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape, (where, k)
        assert torch.equal(a[k], b[k]), (where, k)


@pytest.mark.parametrize("task", ["formation", "path_following"])
def test_step_and_maybe_reset_matches_envbase(task):
    """UsvFleetEnv's own step_and_maybe_reset gives EnvBase's keys and values, entry by entry,
    through full and partial resets (episodes of random length, a follower that leaves), with
    a policy's extra entries (in a group and at the root) in the tensordict."""
    from torchrl.envs import EnvBase

    kw = dict(
        num_envs=6,
        task=task,
        num_followers=2,
        max_steps=9,
        random_y_e=(-2, 2),
        corridor=10.5,  # some episodes end early at the corridor: partial resets
        action_out_of_bounds="clip",
    )
    ours, ref = UsvFleetEnv(seed=3, **kw), UsvFleetEnv(seed=3, **kw)
    td_a, td_b = ours.reset(), ref.reset()
    g = torch.Generator().manual_seed(0)
    resets = {"partial": 0, "all": 0}
    for k in range(40):
        for e in (ours, ref):
            if k == 4:  # two envs lose a follower: a partial reset
                e.remove_agent("follower_1", env_mask=torch.tensor([1, 0, 0, 0, 1, 0]).bool())
            if k == 20:  # every env does: a full reset
                e.remove_agent("follower_0")
        act = ours.full_action_spec.rand()
        for grp in ours.groups:
            a = torch.rand(act[grp, "action"].shape, generator=g) * 2.0 - 0.5
            act[grp, "action"] = a
            act[grp, "loc"] = a + 1.0  # a policy's output beside the action
        act["collector", "traj_ids"] = torch.arange(6) + k
        td_a.update(act.clone())
        td_b.update(act.clone())
        step_a, td_a = ours.step_and_maybe_reset(td_a)
        step_b, td_b = EnvBase._step_and_maybe_reset(ref, td_b)
        _assert_same_td(step_a, step_b, f"step {k}")
        _assert_same_td(td_a, td_b, f"next root {k}")
        done = step_a["next", "done"].reshape(-1)
        if bool(done.all()):
            resets["all"] += 1
        elif bool(done.any()):
            resets["partial"] += 1
    assert resets["partial"] >= 2 and resets["all"] >= 1, resets


def test_step_and_maybe_reset_generic_inputs_take_envbase_path():
    """A tensordict the own path does not cover (here a preset "next") gives EnvBase's result."""
    env = UsvFleetEnv(num_envs=2, task="formation", num_followers=1, seed=0)
    td = env.reset()
    td.update(env.full_action_spec.zero())
    td["next"] = td.select(*[k for k in td.keys() if k != "next"]).empty()
    step, root = env.step_and_maybe_reset(td)
    assert ("next", "leader", "observation") in step.keys(True)
    assert root["leader", "observation"].shape == (2, 1, 6)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA")
def test_cuda():
    from torchrl.envs.utils import check_env_specs

    env = UsvFleetEnv(num_envs=8, task="formation", device="cuda")
    check_env_specs(env)
    td = env.rollout(20)
    assert td.device.type == "cuda"


# ------------------------------------------------------------------------- parity
@pytest.mark.parametrize("task", ["formation", "path_following"])
def test_parity_pettingzoo_wrapper_native(task):
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper

    kw = dict(
        task=task,
        num_followers=2,
        sim={"dtype": "float64"},
        random_y_e=(-2, 2),
        random_speed=(0.5, 1.5),
    )
    pz = usv_fleet_v0.parallel_env(**kw)
    w = PettingZooWrapper(usv_fleet_v0.parallel_env(**kw), seed=5)
    nat = UsvFleetEnv(num_envs=1, seed=5, **kw)
    _obs, _ = pz.reset(seed=5)
    tw, tn = w.reset(seed=5), nat.reset()  # the wrapper already drew one reset at construction
    rng = np.random.default_rng(1)
    lo = pz.action_space("follower_0").low
    hi = pz.action_space("follower_0").high
    steps = 0
    while pz.agents:
        a = rng.uniform(lo, hi, size=(3, 1)).astype(np.float32)
        o, r, te, tr, _ = pz.step({n: a[i] for i, n in enumerate(pz.possible_agents)})
        at = torch.from_numpy(a)
        tw["leader", "action"], tw["follower", "action"] = at[:1], at[1:]
        tn["leader", "action"], tn["follower", "action"] = at[None, :1], at[None, 1:]
        tw, tn = w.step(tw), nat.step(tn)
        for g, names in (("leader", ["leader_0"]), ("follower", ["follower_0", "follower_1"])):
            po = torch.from_numpy(np.stack([o[n] for n in names]))
            pr = torch.tensor([[r[n]] for n in names], dtype=torch.float32)
            pd = torch.tensor([[te[n] or tr[n]] for n in names])
            for td, lead in ((tw["next"], ()), (tn["next"], (0,))):
                torch.testing.assert_close(td[g, "observation"][lead], po, rtol=1e-6, atol=1e-6)
                torch.testing.assert_close(td[g, "reward"][lead], pr, rtol=1e-6, atol=1e-6)
                assert torch.equal(td[g, "done"][lead], pd)
                assert torch.equal(
                    td[g, "terminated"][lead], torch.tensor([[te[n]] for n in names])
                )
            torch.testing.assert_close(
                tw["next", g, "info", "y_e"], tn["next", g, "info", "y_e"][0]
            )
        assert torch.equal(tw["next", "done"], tn["next", "done"][0])
        tw, tn = tw["next"].clone(), tn["next"].clone()
        steps += 1
    assert steps == 600


# ------------------------------------------------------------------------- render
def test_render_rgb_array_and_gif(tmp_path):
    env = usv_fleet_v0.parallel_env(
        task="formation", num_followers=2, render_mode="rgb_array", max_steps=10
    )
    env.reset(seed=0)
    frames = [env.render()]
    for _ in range(3):
        env.step({a: np.ones(1, np.float32) for a in env.agents})
        frames.append(env.render())
    assert frames[0].dtype == np.uint8 and frames[0].ndim == 3 and frames[0].shape[2] == 3
    assert not np.array_equal(frames[0], frames[-1])
    p = save_gif(frames, tmp_path / "ep.gif")
    from PIL import Image

    assert Image.open(p).n_frames == 4
    env.close()
    with pytest.raises(ValueError, match="render_mode"):
        usv_fleet_v0.parallel_env(render_mode="video")


# ------------------------------------------------------------------------ compile
@pytest.mark.slow
def test_compiled_step_matches_eager():
    """sim.compile=True (the whole step as one graph) gives the eager results to float
    tolerance, and a bad action raises in "raise" mode without advancing the state."""
    from usv_marl.envs.fleet import FleetConfig, FleetTask

    kw = dict(
        task="formation", num_followers=2, max_steps=40, faults=[{"agent": "follower_1", "t": 0.5}]
    )
    eager = FleetTask(FleetConfig(**kw), num_envs=2)
    comp = FleetTask(FleetConfig(**kw, sim={"compile": True}), num_envs=2)
    eager.reset(seed=3), comp.reset(seed=3)
    g = torch.Generator().manual_seed(0)
    for _k in range(25):
        a = eager.act_high * torch.rand(2, 3, generator=g)
        oe, oc = eager.step(a), comp.step(a)
        for x, y in zip(oe, oc):
            torch.testing.assert_close(x, y, rtol=1e-4, atol=1e-4)
    for x, y in zip(eager.core.state, comp.core.state):
        torch.testing.assert_close(x, y, rtol=1e-4, atol=1e-4)
    before = [x.clone() for x in comp.core.state]
    with pytest.raises(ValueError, match="follower_0"):
        comp.step(torch.tensor([[1.0, 5.0, 1.0], [1.0, 1.0, 1.0]]))
    assert all(torch.equal(x, y) for x, y in zip(before, comp.core.state))
    assert int(comp.core.steps[0, 0]) == 25


@pytest.mark.slow
@pytest.mark.parametrize(
    "kw",
    [
        dict(
            task="formation",
            potential_field=True,
            route=[[0.0, 0.0], [3.5, 0.0], [3.5, 40.0]],
            followers=[{"offset": -1.0, "alpha_d_deg": 135.0, "start_along": -1.5}],
            num_followers=1,
            acceptance_radius=1.0,
            initial_u=1.0,
            max_steps=70,
            turn_speed={"speed": 0.5, "before": 1.5, "after": 1.0},
            speed_burst={"start": 0.2, "end": 0.6, "speed": 1.5},
            action_out_of_bounds="clip",
        ),
        dict(
            num_followers=1,
            pf_integral=True,
            random_route={"legs": [2, 3], "max_turn_deg": 90.0, "leg_length": [3.0, 4.0]},
            acceptance_radius=1.0,
            initial_y_e=0.0,
            initial_u=1.0,
            max_steps=60,
        ),
    ],
    ids=["formation_route", "pf_random_route"],
)
def test_the_traced_step_matches_eager_and_is_one_graph(kw):
    """The traced step (compilation.Traced, what sim.compile runs) gives the eager results
    over episodes that switch legs, slow down near turns, clip actions and end and restart
    (partial resets); and Dynamo compiles the same step with fullgraph=True, so no Python
    branch in it depends on a tensor's value (what the trace relies on)."""
    from usv_marl.compilation import Layout, Traced
    from usv_marl.envs.fleet import FleetConfig, FleetTask

    def step_args(task, a):
        c = task.core
        return (
            c.state,
            c.ctrl,
            c.steps,
            c.time_offset,
            c.disturbance_gain,
            task.carry,
            task.scen,
            a,
            True,
        )

    eager = FleetTask(FleetConfig(**kw), num_envs=3)
    comp = FleetTask(FleetConfig(**kw, sim={"compile": True}), num_envs=3)
    assert isinstance(comp._step_fn, Traced)
    eager.reset(seed=5), comp.reset(seed=5)
    g = torch.Generator().manual_seed(1)
    lo, hi = eager.act_low, eager.act_high
    switched = ended = 0
    for _k in range(100):
        a = lo + (hi - lo) * (1.2 * torch.rand(3, lo.numel(), generator=g) - 0.1)
        oe, oc = eager.step(a, checked=True), comp.step(a, checked=True)
        for x, y in zip(oe, oc, strict=True):
            torch.testing.assert_close(x, y, rtol=1e-4, atol=1e-4)
        switched += int((eager.carry.leg > 0).sum())
        done = (oe.terminated | oe.truncated).any(dim=1)
        assert torch.equal(oc.ended[:, 0], done) and torch.equal(
            oc.ended[:, 1], oe.terminated.any(1)
        )
        # the table is written column by column: each info entry of the envs is one plane
        assert oc.table.permute(2, 0, 1).is_contiguous()
        if bool(done.any()):
            ended += int(done.sum())
            eager.reset(mask=done), comp.reset(mask=done)
    assert switched > 0 and ended > 0, (switched, ended)
    # one graph for the whole run, built here or loaded from a package an earlier process built
    assert comp._step_fn.traces + comp._step_fn.loads == 1 and not comp._step_fn.fell_back
    torch.compile(comp._step_pure, fullgraph=True, backend="eager")(*step_args(comp, a))
    # every input is contiguous after a full reset and after partial ones, as the package's
    # stride checks want (a view would be copied again at every call)
    fresh = FleetTask(FleetConfig(**kw), num_envs=3)
    fresh.reset(seed=5)
    for task in (comp, fresh):
        args = step_args(task, a)
        assert all(x.is_contiguous() for x in Layout(args).flatten(args))


def test_reset_to_starts_the_given_episodes():
    """FleetTask.reset_to (what the evaluation uses) installs each episode's own pose,
    velocity, route, speed and phase of omega(t): the first observation is X_PF of that pose
    to the first leg, the vessel moves at its own speed, and each route switches on its own."""
    from usv_marl.config import SimConfig
    from usv_marl.envs.fleet import FleetConfig, FleetTask
    from usv_marl.geometry import PF_OBSERVATION

    cfg = FleetConfig(
        num_followers=0, route=[[0.0, 0.0], [40.0, 0.0], [40.0, 40.0]], sim=SimConfig()
    )
    task = FleetTask(cfg, num_envs=2)
    wp = torch.tensor(
        [[[0.0, 0.0], [40.0, 0.0], [40.0, 40.0]], [[0.0, 0.0], [0.0, 8.0], [30.0, 8.0]]]
    )
    pose = (
        torch.tensor([[0.0], [2.0]]),
        torch.tensor([[-3.0], [6.0]]),
        torch.tensor([[0.0], [math.pi / 2]]),
    )
    out = task.reset_to(pose, wp[:, None], 1, torch.tensor([1.0, 0.6]), (0.5, 0.0, 0.0), 7.0)
    y_e, x_e = (out.obs_pf[:, 0, PF_OBSERVATION.index(k)] for k in ("y_e", "x_e"))
    torch.testing.assert_close(y_e, torch.tensor([-3.0, -2.0]))  # episode 1's first leg runs east
    torch.testing.assert_close(x_e, torch.tensor([-40.0, -2.0]))
    assert torch.all(task.core.time_offset == 7.0) and torch.all(task.core.state.u == 0.5)
    for _ in range(20):
        out = task.step(torch.zeros(2, 1))
    torch.testing.assert_close(task.last_command, torch.tensor([[1.0], [0.6]]))
    # episode 1 starts inside its first leg's acceptance circle: it switches at its first step
    assert task.carry.leg[:, 0].tolist() == [0, 1]

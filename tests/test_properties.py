"""Property-based tests (hypothesis) of the dynamics, the closed loop and the env step.

Derandomised (a fixed example database-free sequence) so CI is deterministic.
"""

import math

import pytest
import torch
from hydra import compose, initialize_config_dir
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.conftest import CONF_DIR
from usv_marl.config import register_configs
from usv_marl.core import NonFiniteStateError, make_core

register_configs()
SETTINGS = settings(
    max_examples=12, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)


def eval_cfg(*ov):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose("evaluate", overrides=[*ov, "figures=false"])


CFG = eval_cfg()
B = 8  # vessels per example


def make(scale: float, check_finite: bool = False, dtype: str = "float32"):
    sc = CFG.scenario
    sim = {**CFG.sim, "check_finite": check_finite, "dtype": dtype}
    from omegaconf import OmegaConf

    dist = OmegaConf.merge(sc.disturbance, {"scale": scale})
    return make_core(CFG.vessel, CFG.controller, OmegaConf.create(sim), (B,), dist, sc.uncertainty)


floats = lambda lo, hi: st.floats(lo, hi, allow_nan=False, allow_infinity=False)


@SETTINGS
@given(
    u0=st.lists(floats(0.0, 2.0), min_size=B, max_size=B),
    r0=st.lists(floats(-0.5, 0.5), min_size=B, max_size=B),
    psi0=st.lists(floats(-3.14, 3.14), min_size=B, max_size=B),
    u_d=st.lists(st.lists(floats(0.0, 2.0), min_size=B, max_size=B), min_size=4, max_size=4),
    r_d=st.lists(st.lists(floats(-0.5, 0.5), min_size=B, max_size=B), min_size=4, max_size=4),
    scale=floats(0.0, 2.0),
)
def test_bounded_commands_never_give_nan_and_respect_saturation(u0, r0, psi0, u_d, r_d, scale):
    """Any commands inside the guidance ranges, any start, disturbance 0-2x and model
    uncertainty: 12 s of closed loop stay finite, the applied forces stay within delta(tau)
    and the speeds stay physically bounded (steady surge at 30 N is about 1.7 m/s)."""
    core = make(scale, check_finite=True)  # raises NonFiniteStateError at the first bad step
    core.reset(0.0, 0.0, torch.tensor(psi0), torch.tensor(u0), 0.0, torch.tensor(r0))
    for seg in range(4):  # four 3 s segments of piecewise-constant commands
        ud, rd = torch.tensor(u_d[seg]), torch.tensor(r_d[seg])
        for _ in range(60):
            info = core.step(ud, rd)
            assert float(info.tau_u.abs().max()) <= core.tau_u_max + 1e-4
            assert float(info.tau_r.abs().max()) <= core.tau_r_max + 1e-4
    s = core.state
    assert all(bool(torch.isfinite(x).all()) for x in s)
    assert (
        float(s.u.abs().max()) < 3.0
        and float(s.v.abs().max()) < 2.0
        and float(s.r.abs().max()) < 2.0
    )


@SETTINGS
@given(
    bad=st.integers(0, B - 1),
    at=st.integers(1, 30),
    value=st.sampled_from([math.nan, math.inf, -math.inf]),
)
def test_non_finite_command_is_caught_at_the_step_with_vehicle_and_time(bad, at, value):
    core = make(1.0, check_finite=True)
    core.reset(0.0, 0.0, 0.0, 1.0)
    u = torch.ones(B)
    for _k in range(at):
        core.step(u, torch.zeros(B))
    u_bad = u.clone()
    u_bad[bad] = value
    before = core.state
    # the new state (at t + dt) is the non-finite one, and the cause is the command
    want = rf"vessel {bad} became non-finite at t = {(at + 1) * 0.05:.2f} s .*its command u_d was not finite"
    with pytest.raises(NonFiniteStateError, match=want):
        core.step(u_bad, torch.zeros(B))
    assert core.state is before  # nothing committed


def fleet(task, **kw):
    from usv_marl.envs.fleet import FleetConfig, FleetTask

    return FleetTask(
        FleetConfig(task=task, num_followers=2 if task == "formation" else 0, **kw), num_envs=3
    )


@SETTINGS
@given(
    task=st.sampled_from(["path_following", "formation"]),
    actions=st.lists(st.lists(floats(0.0, 1.0), min_size=9, max_size=9), min_size=20, max_size=20),
    seed=st.integers(0, 2**16),
)
def test_env_step_in_space_is_finite(task, actions, seed):
    """Random in-space actions from random (seeded) starts: observations, rewards and the
    vessel state stay finite for 20 steps."""
    t = fleet(task, random_y_e=(-15.0, 15.0), random_psi_deg=(-45.0, 45.0), random_speed=(0.5, 1.5))
    t.reset(seed=seed)
    lo, hi = t.act_low, t.act_high
    for a in actions:
        frac = torch.tensor(a[: 3 * t.A], dtype=t.dtype).reshape(3, t.A)
        out = t.step(lo + frac * (hi - lo))
        for x in (out.obs_pf, out.obs_f, out.reward, out.info):
            assert bool(torch.isfinite(x).all())


@SETTINGS
@given(excess=floats(1e-3, 100.0), sign=st.sampled_from([-1.0, 1.0]), agent=st.integers(0, 2))
def test_out_of_space_action_raises_or_is_clipped_as_documented(excess, sign, agent):
    """Default ``action_out_of_bounds=raise``: a clear error naming the agent, nothing
    committed. ``clip``: the same step as the action clipped to the space."""
    names = ["leader_0", "follower_0", "follower_1"]
    r = fleet("formation", leader_controlled=True)
    r.reset(seed=1)
    a = ((r.act_low + r.act_high) / 2).expand(3, 3).clone()
    a[1, agent] = (r.act_high[agent] if sign > 0 else r.act_low[agent]) + sign * excess
    x0 = r.core.state.x.clone()
    with pytest.raises(ValueError, match=rf"action of '{names[agent]}' \(env 1\)"):
        r.step(a)
    assert torch.equal(r.core.state.x, x0)
    c1, c2 = (
        fleet("formation", leader_controlled=True, action_out_of_bounds="clip"),
        fleet("formation", leader_controlled=True),
    )
    c1.reset(seed=1)
    c2.reset(seed=1)
    o1 = c1.step(a)
    o2 = c2.step(torch.minimum(torch.maximum(a, c2.act_low), c2.act_high))
    assert torch.equal(o1.obs_pf, o2.obs_pf) and torch.equal(o1.reward, o2.reward)


def test_nan_action_raises_in_raise_mode_and_is_zero_in_clip_mode():
    r = fleet("path_following")
    r.reset(seed=0)
    a = torch.zeros(3, 1)
    a[2, 0] = math.nan
    with pytest.raises(ValueError, match=r"action of 'leader_0' \(env 2\) is nan"):
        r.step(a)
    c1, c2 = fleet("path_following", action_out_of_bounds="clip"), fleet("path_following")
    c1.reset(seed=0)
    c2.reset(seed=0)
    assert torch.equal(c1.step(a).obs_pf, c2.step(torch.zeros(3, 1)).obs_pf)

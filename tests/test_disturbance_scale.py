"""env.random_disturbance_scale (not in the letter; docs/training.md): each training episode draws
a factor k_w on the amplitude of omega(t), shared by its vessels."""

import pytest
import torch

from usv_marl.disturbance import ExternalForces
from usv_marl.envs.fleet import FleetConfig, FleetTask
from usv_marl.vessel import VesselState


def _task(n=8, task="path_following", **kw):
    cfg = FleetConfig(
        task=task,
        num_followers=0 if task == "path_following" else 2,
        random_speed=(0.5, 1.5),
        random_y_e=(-10.0, 10.0),
        random_time_offset=(0.0, 600.0),
        uncertainty=False,
        sim={"compile": False},
        **kw,
    )
    return FleetTask(cfg, num_envs=n)


def _run(task, steps=200, seed=3):
    task.reset(seed=seed)
    a = torch.full((task.E, task.A), 0.1 if task.A == 1 else 1.0)
    for _ in range(steps):
        task.step(a)
    return torch.stack(tuple(task.core.state))


def test_the_gain_scales_omega_in_the_body_frame():
    s = VesselState.zeros((3,), "cpu", torch.float64)._replace(
        psi=torch.tensor([0.0, 1.0, -2.5], dtype=torch.float64)
    )
    t = torch.tensor([0.0, 7.3, 120.0], dtype=torch.float64)
    base = ExternalForces(uncertainty=False).drawn(10.0)(t, s)
    k = torch.tensor([0.0, 0.5, 1.7], dtype=torch.float64)
    scaled = ExternalForces(uncertainty=False).drawn(10.0, k)(t, s)
    for b, g in zip(base, scaled, strict=True):
        torch.testing.assert_close(g, k * b, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("k", [0.0, 0.6, 1.8])
def test_a_fixed_draw_is_the_scenario_at_that_amplitude(k):
    """k_w = k in every episode sails as the disturbance's scale = k (k = 0: as with it off)."""
    drawn = _run(_task(random_disturbance_scale=(k, k)))
    fixed = _run(_task(disturbance={"scale": k}) if k > 0 else _task(disturbance=False))
    torch.testing.assert_close(drawn, fixed, rtol=0.0, atol=0.0)
    assert not torch.equal(drawn, _run(_task()))  # and the amplitude matters


@pytest.mark.parametrize("task", ["path_following", "formation"])
def test_each_episode_draws_one_gain_for_its_vessels(task):
    t = _task(n=256, task=task, random_disturbance_scale=(0.5, 1.5))
    t.reset(seed=1)
    k = t.core.disturbance_gain
    assert k.min() >= 0.5 and k.max() <= 1.5 and k.std() > 0.2
    assert torch.equal(k, k[:, :1].expand_as(k))  # one current per episode
    t.reset(seed=1)
    assert torch.equal(t.core.disturbance_gain, k)  # seeded by reset(seed=...)
    assert torch.equal(t.initial_conditions()["disturbance_gain"], k[:, 0])


def test_switching_it_on_leaves_every_other_draw_unchanged():
    off, on = _task(n=32), _task(n=32, random_disturbance_scale=(0.0, 2.0))
    off.reset(seed=4), on.reset(seed=4)
    a, b = off.initial_conditions(), on.initial_conditions()
    for key in ("start", "end", "speed", "time_offset"):
        assert torch.equal(a[key], b[key]), key
    for x, y in zip(a["pose"], b["pose"], strict=True):
        assert torch.equal(x, y)
    assert torch.all(off.core.disturbance_gain == 1.0)


def test_a_partial_reset_redraws_only_the_ended_episodes_and_the_state_round_trips():
    t = _task(n=16, random_disturbance_scale=(0.0, 2.0))
    t.reset(seed=2)
    before = t.core.disturbance_gain.clone()
    mask = torch.arange(16) % 2 == 0
    t.reset(mask=mask)
    after = t.core.disturbance_gain
    assert torch.equal(after[~mask], before[~mask])
    assert not torch.equal(after[mask], before[mask])
    saved = t.state_dict()
    fresh = _task(n=16, random_disturbance_scale=(0.0, 2.0))
    fresh.load_state_dict(saved)
    assert torch.equal(fresh.core.disturbance_gain, after)
    del saved["core"]["disturbance_gain"]  # a state saved before the gain: k_w = 1
    fresh.load_state_dict(saved)
    assert torch.all(fresh.core.disturbance_gain == 1.0)


@pytest.mark.parametrize(
    "bad", [(1.5, 0.5), (-0.1, 1.0), (0.5,), (0.0, float("inf")), 1.0, ("a", 1.0)]
)
def test_bad_ranges_fail_naming_the_option(bad):
    with pytest.raises(ValueError, match="^random_disturbance_scale"):
        _task(random_disturbance_scale=bad)

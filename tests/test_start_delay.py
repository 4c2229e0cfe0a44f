"""env.random_start_delay (not in the letter; docs/training.md): a path-following episode lies at
rest in the current for a drawn delay, then runs at its speed."""

import pytest
import torch

from usv_marl.envs.fleet import FleetConfig, FleetTask


def _task(delay, n=64, **kw):
    cfg = FleetConfig(
        task="path_following",
        num_followers=0,
        random_speed=(1.0, 1.0),
        random_start_delay=delay,
        sim={"compile": False},
        **kw,
    )
    return FleetTask(cfg, num_envs=n)


def test_u_d_is_zero_until_each_episodes_delay_then_its_speed():
    task = _task((0.0, 4.0))
    task.reset(seed=0)
    delay = task.scen.start_delay.clone()
    assert delay.min() >= 0.0 and delay.max() <= 4.0 and delay.std() > 0.5  # drawn per episode
    a = torch.zeros(task.E, 1)
    u_rest = []
    for k in range(120):  # 6 s
        task.step(a)
        t = (k + 1) * task.dt
        # the command applied at time t - dt (the step starts there)
        expect = torch.where(delay <= t - task.dt + 1e-6, 1.0, 0.0)
        torch.testing.assert_close(task.last_command[:, 0], expect.to(task.last_command.dtype))
        waiting = delay > t + 0.5
        if waiting.any():
            u_rest.append(task.core.state.u[waiting, 0].abs().max())
    # at rest the surge stays near zero (the current alone moves the vessel); after, it runs
    assert max(u_rest) < 0.05 and task.core.state.u[:, 0].min() > 0.7


def test_off_by_default_draws_and_steps_as_before():
    """The option off draws nothing more (every other draw is the same) and applies u_d from
    t = 0; on, the other draws are the same too (the delay is drawn last)."""
    off, on = _task(None, random_y_e=(-15.0, 15.0)), _task((0.0, 10.0), random_y_e=(-15.0, 15.0))
    off.reset(seed=3), on.reset(seed=3)
    assert torch.equal(off.scen.start_delay, torch.zeros(64, dtype=off.scen.start_delay.dtype))
    torch.testing.assert_close(off.core.state.y, on.core.state.y)
    off.step(torch.zeros(64, 1))
    assert torch.equal(off.last_command, torch.ones_like(off.last_command))


@pytest.mark.parametrize("bad", [(2.0, 1.0), (-1.0, 1.0), (1.0,)])
def test_bad_delay_is_one_line(bad):
    with pytest.raises(ValueError, match="random_start_delay"):
        _task(bad, n=1)


def test_delay_is_for_path_following_only():
    with pytest.raises(ValueError, match="random_start_delay.*formation"):
        FleetTask(FleetConfig(task="formation", random_start_delay=(0.0, 1.0)), num_envs=1)

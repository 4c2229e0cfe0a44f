"""heading_hold_speed (not in the letter; docs/model.md, "Formation headings at low speed"): in
the formation task, below a surge speed U_h each vessel's heading command blends into plain LOS,
r_d = w r_law + (1 - w) sat(k_psi wrap(psi_d - psi)), w = clamp(u / U_h, 0, 1)."""

import math

import pytest
import torch

from usv_marl.config import ConfigError
from usv_marl.envs.fleet import INFO_KEYS, FleetConfig, FleetTask


def _task(hold, law="clos", psi_deg=20.0, **kw):
    cfg = FleetConfig(
        task="formation",
        num_followers=2,
        heading_policy=law,
        heading_hold_speed=hold,
        initial_psi_deg=psi_deg,
        sim={"compile": False},
        **kw,
    )
    return FleetTask(cfg, num_envs=4)


def _r_d(task, steps=1):
    """The r_d every vessel applied, per step (steps, E, A); the followers are told u_d = 0."""
    task.reset(seed=0)
    a = torch.zeros(task.E, task.A)
    return torch.stack([task.step(a).table[..., INFO_KEYS.index("r_d")] for _ in range(steps)])


def test_at_rest_every_vessel_steers_by_plain_los():
    """Everyone starts at rest (u = 0, so w = 0) on its path, 20 deg off its heading: the command
    is LOS's, k_psi wrap(psi_d - psi) = -0.349 rad/s, whatever the law; off, CLOS's is not."""
    los = _r_d(_task(None, "los"))[0]
    torch.testing.assert_close(los, torch.full_like(los, -math.radians(20.0)))
    for law in ("clos", "los"):
        torch.testing.assert_close(_r_d(_task(0.5, law))[0], los)
    assert (_r_d(_task(None, "clos"))[0] - los).abs().min() > 0.05
    # saturated at r_max = 0.5 rad/s beyond 28.6 deg
    on = _r_d(_task(0.5, psi_deg=40.0))[0]
    torch.testing.assert_close(on, torch.full_like(on, -0.5))


def test_the_blend_follows_the_surge_speed():
    """In still water, followers told u_d = 0 stay at rest, so LOS steers them; the leader
    speeds up to u_c = 1 m/s, past U_h, and its own law (CLOS) takes over: it steers as with the
    option off once the start has died out."""
    calm = {"disturbance": False, "uncertainty": False}
    on, off = _r_d(_task(0.5, **calm), 300), _r_d(_task(None, **calm), 300)
    los = _r_d(_task(None, "los", **calm), 300)
    # (a vessel turning at rest gains a little surge and sway, hence not exactly LOS's)
    assert (on[..., 1:] - los[..., 1:]).abs().max() < 0.01
    assert (off[..., 1:] - los[..., 1:]).abs().max() > 0.05
    assert (on[:50, :, 0] - off[:50, :, 0]).abs().max() > 0.1  # the first 2.5 s of 15 s
    assert (on[-50:, :, 0] - off[-50:, :, 0]).abs().max() < 0.02  # the last 2.5 s


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan")])
def test_bad_hold_speed_is_one_line(bad):
    with pytest.raises(ValueError, match="heading_hold_speed"):
        _task(bad)


def test_hold_speed_is_for_the_formation_task_only():
    with pytest.raises(ValueError, match="heading_hold_speed.*formation"):
        FleetTask(FleetConfig(task="path_following", heading_hold_speed=0.5), num_envs=1)


def test_bad_hold_speed_in_a_scenario_names_its_key(compose_eval):
    from usv_marl.config import validate_formation_scenario

    cfg = compose_eval("scenario=paper_formation", "scenario.heading_hold_speed=-0.5")
    with pytest.raises(ConfigError, match="scenario.heading_hold_speed: must be null or"):
        validate_formation_scenario(cfg.scenario)


def test_a_waiting_follower_forms_under_clos(compose_eval, tmp_path):
    """paper_formation with CLOS steering every vessel, at the current's phase 300 s: Follower1
    (10 m ahead of its slot) waits at rest, CLOS reads the drift as its course and turns it away,
    and it never holds its 1 deg band before the burst at 20 s; with the option (the scenario's
    default) it forms by 20 s and the fleet recovers by 31 s (measured with the shipped FACN:
    Follower1 13.3 s; results log, 2026-12-24)."""
    from usv_marl.evaluate import run

    def fleet(hold):
        cfg = compose_eval(
            "scenario=paper_formation",
            "formation.heading=clos",
            "scenario.disturbance.time_offset=300",
            f"scenario.heading_hold_speed={hold}",
        )
        return run(cfg, tmp_path / str(hold))

    off, on = fleet("null"), fleet(0.5)
    assert off["followers"][0]["formation_time_s"] is None
    assert on["followers"][0]["formation_time_s"] is not None
    assert on["formation_time_s"] <= 20.0 and on["recovery_time_s"] <= 31.0

"""A waiting follower keeps station (usv_marl/station_keeping.py, docs/model.md "Station
keeping while a follower waits") and waits at its corner (route.corner_wait_factor): the force
observer against the force eq. (1) was given, the hold heading's geometry, the closed loop
against a follower left to drift, and the survey's goals with the shipped policies."""

import math

import pytest
import torch

from usv_marl.config import ConfigError
from usv_marl.disturbance import ExternalForces
from usv_marl.envs.fleet import INFO_KEYS, FleetConfig, FleetTask
from usv_marl.route import corner_wait_factor
from usv_marl.station_keeping import (
    StationKeeping,
    force_residual,
    hold_heading,
    observe_force,
    waiting_weight,
)
from usv_marl.vessel import CyberShip2, VesselState, integrate

F64 = torch.float64
SK = {
    "speed": 0.5,
    "time_constant": 2.0,
    "min_force": 0.5,
    "cross_track_gain": 0.3,
    "max_surge": 0.3,
}


def test_the_observer_recovers_the_external_force_of_eq_1():
    """A CyberShip II under the letter's omega(t) and Delta(eta, nu) at four phases, driven by
    time-varying (tau_u, tau_r) and integrated by RK4: the residual of the nominal model,
    low-passed, follows the same low-pass of the true NED force J(psi) [X, Y] to within 0.2 N
    (5 % of its mean size of 2.7-4.7 N; the one-step residual is first order in dt)."""
    p, dt, T_f = CyberShip2(), 0.05, 2.0
    ext = ExternalForces(time_offset=torch.tensor([0.0, 150.0, 300.0, 450.0], dtype=F64))
    s = VesselState(*(torch.zeros(4, dtype=F64) for _ in range(6)))
    f_hat = torch.zeros(4, 2, dtype=F64)
    f_true = torch.zeros(4, 2, dtype=F64)
    err, size, speed, turn = [], [], 0.0, 0.0
    for k in range(1200):  # 60 s
        t = torch.tensor(k * dt, dtype=F64)
        tau_u = 4.0 + 3.0 * torch.sin(0.3 * t).expand(4)
        tau_r = 0.3 * torch.sin(0.5 * t).expand(4)
        c, sn = torch.cos(s.psi), torch.sin(s.psi)
        b = ext.body(s, c, sn, ext.earth(t + 0.5 * dt))  # the force over the step, at its middle
        true = torch.stack((c * b.X - sn * b.Y, sn * b.X + c * b.Y), dim=-1)
        s1 = integrate(p, s, t, dt, tau_u, tau_r, ext)
        f_hat = observe_force(f_hat, force_residual(p, s, s1, tau_u, tau_r, dt), dt, T_f)
        f_true = observe_force(f_true, true, dt, T_f)
        s = s1
        speed, turn = max(speed, float(s.u.abs().max())), max(turn, float(s.r.abs().max()))
        if k * dt >= 10.0:
            err.append((f_hat - f_true).norm(dim=-1))
            size.append(f_true.norm(dim=-1))
    err, size = torch.stack(err), torch.stack(size)
    assert float(err.max()) < 0.2, err.max(0).values
    assert bool((err.max(0).values < 0.05 * size.mean(0)).all())
    assert speed > 0.3 and turn > 0.1  # it moved and turned, not only lay at rest


def test_the_hold_heading_puts_bow_or_stern_against_the_force_within_90_deg_of_the_course():
    south = torch.tensor([[-2.0, 0.0]] * 4, dtype=F64)  # F pushes south: its axis runs N-S
    gamma = torch.tensor([0.0, math.pi, math.pi / 3, -2.0], dtype=F64)
    psi_h = hold_heading(south, gamma, 0.5)
    # course north or 60 deg: bow north (against F); course south or -115 deg: stern north
    torch.testing.assert_close(torch.cos(psi_h), torch.tensor([1.0, -1.0, 1.0, -1.0], dtype=F64))
    torch.testing.assert_close(torch.sin(psi_h), torch.zeros(4, dtype=F64), atol=1e-12, rtol=0)
    weak = hold_heading(torch.full((4, 2), 0.3, dtype=F64), gamma, 0.5)  # |F| = 0.42 N
    torch.testing.assert_close(weak, gamma)


def test_the_waiting_weight_needs_a_vessel_slow_and_told_to_stay():
    """Full at rest, and at its own hold surge (up to max_surge = 0.3 m/s, backwards too); none
    once the command or the surge speed reaches speed = 0.5 m/s."""
    sk = StationKeeping(**SK)
    u_d = torch.tensor([0.0, 0.0, 0.0, 0.0, 0.25, 0.6, 0.0])
    u = torch.tensor([0.0, 0.3, -0.3, 0.4, 0.0, 0.0, 1.5])
    torch.testing.assert_close(
        waiting_weight(u_d, u, sk), torch.tensor([1.0, 1.0, 1.0, 0.5, 0.5, 0.0, 0.0])
    )


def test_the_corner_wait_factor():
    """A follower on the leader's next leg's course while the leader's leg differs: cos of the
    angle between its leg and the leader's, clamped at 0; otherwise 1."""
    r = math.radians
    g_f = torch.tensor([r(90.0), r(60.0), r(90.0), r(0.0), r(135.0)])
    g_lead = torch.tensor([0.0, 0.0, 0.0, 0.0, 0.0])
    g_next = torch.tensor([r(90.0), r(60.0), r(45.0), r(90.0), r(135.0)])
    torch.testing.assert_close(
        corner_wait_factor(g_f, g_lead, g_next),
        torch.tensor([0.0, 0.5, 1.0, 1.0, 0.0]),
        atol=1e-6,
        rtol=0,
    )


def _waiting_fleet(sk):
    """Two followers told u_d = 0 for 40 s in the letter's current, at four of its phases."""
    task = FleetTask(
        FleetConfig(
            task="formation",
            num_followers=2,
            heading_policy="los",
            heading_hold_speed=0.5,
            follower_station_keeping=sk,
            random_time_offset=(0.0, 450.0),
            sim={"compile": False},
            max_steps=1000,
        ),
        num_envs=4,
    )
    task.reset(seed=0)
    a = torch.zeros(task.E, task.A)
    y_e = torch.stack([task.step(a).table[:, 1:, INFO_KEYS.index("y_e")].abs() for _ in range(800)])
    return y_e, task


def test_a_waiting_follower_keeps_station_where_it_drifted_metres_without():
    """Without station keeping the followers drift 3-7 m off their paths in 40 s; with it they
    turn bow or stern into the observed force, stay within a fraction of that, and end within
    1 m of their paths, nearly at rest in sway."""
    off, _ = _waiting_fleet(None)
    on, task = _waiting_fleet(SK)
    worst_off, worst_on = off.amax(0), on.amax(0)  # (E, N)
    assert float(worst_off.min()) > 3.0, worst_off
    assert bool((worst_on < 0.4 * worst_off).all()), (worst_on, worst_off)
    assert float(on[-1].max()) < 1.0, on[-1]
    assert float(task.core.state.v[:, 1:].abs().max()) < 0.25
    assert float(task.carry.f_hat[:, 1:].norm(dim=-1).min()) > 1.0  # it saw the current


def test_bad_station_keeping_is_one_line(compose_eval, tmp_path):
    from usv_marl.evaluate import run

    for key, bad in (("time_constant", 0), ("max_surge", "nan"), ("speed", -1), ("speed", 0.2)):
        with pytest.raises(ConfigError) as err:
            run(
                compose_eval("scenario=survey", f"scenario.follower_station_keeping.{key}={bad}"),
                tmp_path,
            )
        msg = str(err.value)
        assert msg.startswith(f"scenario.follower_station_keeping.{key}:"), msg
        assert "\n" not in msg
    with pytest.raises(ValueError, match="^follower_station_keeping must be"):
        FleetConfig(task="formation", follower_station_keeping={**SK, "speed": 0.0})
    with pytest.raises(ValueError, match="^follower_station_keeping: speed must exceed max_surge"):
        FleetConfig(task="formation", follower_station_keeping={**SK, "speed": 0.3})
    with pytest.raises(ValueError, match="^follower_station_keeping: acts on the formation"):
        FleetConfig(task="path_following", follower_station_keeping=SK)
    with pytest.raises(ValueError, match="^follower_corner_wait: acts on the formation task on"):
        FleetConfig(task="formation", follower_corner_wait=True)
    assert set(SK) == set(StationKeeping._fields)


@pytest.mark.slow
@pytest.mark.parametrize("phase", [0, 300])
def test_the_default_survey_meets_its_goals_with_the_shipped_policies(
    phase, compose_eval, tmp_path
):
    """Issue 20's survey goals on ``scenario=survey`` (2 followers) with the shipped PFACN and
    FACN, at the default phase of the current and at 300 s: the route is completed, each
    follower keeps formation >= 80 % of the time and is back within 20 s of every leader switch.
    Measured on AMD EPYC (results log, 2026-12-24): 0.833 / 0.841 and at most 19.25 s; at 300 s
    0.829 / 0.845 and 17.3 s. With the survey's options before, 0.747 / 0.768 and 20.2-64.1 s;
    0.738 / 0.656 and up to 92.8 s."""
    from usv_marl.evaluate import run

    m = run(compose_eval("scenario=survey", f"scenario.disturbance.time_offset={phase}"), tmp_path)
    assert m["route_completed"]
    for f in m["followers"]:
        assert f["formation_kept_fraction"] >= 0.8, f
        assert len(f["turn_recovery_s"]) == 6 and max(f["turn_recovery_s"]) <= 20.0, f


def test_an_inner_follower_that_turned_first_waits_at_its_corner():
    """A leader 80 m before its starboard turn, its inner follower already past its own corner
    (inside that corner's circle, so on its next leg after one step): with
    follower_corner_wait its u_d is 0 there (perpendicular legs) and the FACN's elsewhere."""
    route = [[0.0, 0.0], [100.0, 0.0], [100.0, 100.0]]
    inner = [[0.0, 10.0], [90.0, 10.0], [90.0, 100.0]]

    def u_d(wait):
        task = FleetTask(
            FleetConfig(
                task="formation",
                num_followers=1,
                followers=[{"offset": 10.0, "alpha_d_deg": 90.0, "start_along": 0.0}],
                route=route,
                follower_corner_wait=wait,
                disturbance=False,
                uncertainty=False,
                max_steps=10,
            ),
            num_envs=1,
        )
        x, y = torch.tensor([[20.0, 88.0]]), torch.tensor([[0.0, 12.0]])
        psi = torch.tensor([[0.0, math.pi / 2]])
        task.reset_to((x, y, psi), torch.tensor([route, inner]), 1, 1.0, velocity=(1.0, 0, 0))
        a = torch.tensor([[0.0, 1.4]])
        task.step(a)
        first = task.last_command[0, 1].item()  # still on its first leg
        assert task.carry.leg[0].tolist() == [0, 1]
        task.step(a)
        return first, task.last_command[0, 1].item()

    assert u_d(False) == pytest.approx((1.4, 1.4))
    assert u_d(True) == pytest.approx((1.4, 0.0), abs=1e-6)

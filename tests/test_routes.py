"""Waypoint routes (usv_marl/route.py): leg switching, offset routes, the route and survey
scenarios' metrics, random routes in the envs, and bad input."""

import math

import numpy as np
import pytest
import torch

from usv_marl.config import (
    ConfigError,
    ControllerConfig,
    GuidanceConfig,
    SimConfig,
    UncertaintyConfig,
    VesselConfig,
)
from usv_marl.geometry import path_errors
from usv_marl.guidance import make_guidance
from usv_marl.metrics import route_metrics
from usv_marl.rollout import BaselineGuidance, Plant, simulate_route
from usv_marl.route import (
    advance,
    as_waypoints,
    current_leg,
    lawnmower,
    leg_ended,
    leg_lengths,
    offset_route,
    random_routes,
    turn_angles,
)
from usv_marl.vessel import VesselState

F64 = torch.float64
ROUTE = [
    [0.0, 0.0],
    [100.0, 0.0],
    [100.0, 60.0],
]  # north 100 m, then a 90 deg turn to starboard (east)


def _switch_time(rule: str, d: float, R: float = 5.0, u: float = 1.0, dt: float = 0.05) -> float:
    """When a point moving north at u along y = d (m) leaves leg 0 of ROUTE."""
    wp = as_waypoints(ROUTE, dtype=F64)[None]
    leg, last = torch.zeros(1, dtype=torch.long), torch.ones(1, dtype=torch.long)
    for k in range(1, 4000):
        s = VesselState(*(torch.tensor([a], dtype=F64) for a in (u * k * dt, d, 0.0, u, 0.0, 0.0)))
        _, end, g = current_leg(wp, leg)
        ended = leg_ended(s.x, s.y, path_errors(s, end, g).x_e, end, R, rule)
        leg, switched, _ = advance(leg, last, ended)
        if bool(switched):
            return k * dt
    raise AssertionError("no switch")


@pytest.mark.parametrize("d", [0.0, 3.0, -4.0])
def test_switch_happens_at_the_acceptance_circle_or_the_along_track_line(d):
    # circle: (x - 100)^2 + d^2 <= R^2 first at x = 100 - sqrt(R^2 - d^2); along-track: x_e >= -R at x = 95
    assert _switch_time("circle", d) == pytest.approx(
        (100 - math.sqrt(25 - d * d)), abs=0.05 + 1e-9
    )
    assert _switch_time("along_track", d) == pytest.approx(95.0, abs=0.05 + 1e-9)


def test_a_circle_passed_wide_is_missed_but_the_along_track_rule_is_not():
    with pytest.raises(AssertionError, match="no switch"):
        _switch_time("circle", 6.0)
    assert _switch_time("along_track", 6.0) == pytest.approx(95.0, abs=0.05 + 1e-9)


def _plant(disturbance=False):
    from usv_marl.config import DisturbanceConfig

    return Plant(
        VesselConfig(),
        ControllerConfig(),
        SimConfig(),
        DisturbanceConfig(enabled=disturbance),
        UncertaintyConfig(enabled=False),
    )


def test_closed_loop_switch_time_on_the_line_and_the_law_restarts():
    # at speed on the first leg with no disturbance, the vessel stays on it: it meets the circle
    # after (L - R) / u = 95 s, then turns onto the second leg and completes the route
    law = BaselineGuidance(make_guidance(GuidanceConfig(name="ilos")))
    s = simulate_route(
        _plant(),
        law,
        as_waypoints(ROUTE),
        1,
        5.0,
        "circle",
        (0.0, 0.0, 0.0),
        1.0,
        200.0,
        velocity=(1.0, 0.0, 0.0),
        stop_when_completed=True,
    )
    t, leg, x, y = s["t"][:, 0], s["leg"][:, 0], s["x"][:, 0], s["y"][:, 0]
    k = int(np.argmax(leg == 1))  # row k: the first whose command was made for leg 1
    assert abs(y[:k]).max() < 0.05  # on the line...
    # ...it switched in the first period that ended inside the circle
    assert x[k] >= 95.0 > x[k - 1]
    assert t[k] == pytest.approx(95.0, abs=1.0)  # (L - R) / u, u held at 1 m/s to within 1 %
    m = route_metrics(
        {k: v[:, 0] for k, v in s.items() if np.ndim(v) == 2},
        turn_angles(as_waypoints(ROUTE)).numpy(),
        0.05,
    )
    assert m["route_completed"] and m["legs_reached"] == 2
    assert m["legs"][0]["max_cross_track_m"] < 0.05  # it held the first leg
    assert m["route_time_s"] < 200.0 and t[-1] < 200.0  # stopped once completed
    assert law.state.integ.abs().max() < 1.0  # ILOS's integral restarted at the switch


def test_offset_route_legs_are_parallel_at_the_offset():
    wp = as_waypoints(lawnmower(4, 150.0, 40.0), dtype=F64)
    assert wp.shape == (8, 2) and torch.allclose(
        leg_lengths(wp), torch.tensor([150.0, 40.0] * 3 + [150.0], dtype=F64)
    )
    assert torch.allclose(turn_angles(wp).abs(), torch.full((6,), math.pi / 2, dtype=F64))
    for off in (10.0, -10.0):
        o = offset_route(wp, off)
        for k in range(7):  # every point of the moved leg k is `off` to starboard of leg k
            a, b = wp[k], wp[k + 1]
            n = torch.stack((-(b - a)[1], (b - a)[0])) / (b - a).norm()
            for p in (o[k], o[k + 1]):
                assert float(((p - a) * n).sum()) == pytest.approx(off, abs=1e-9)
    # the starboard follower is inside the first two turns
    inner = leg_lengths(offset_route(wp, 10.0))
    assert float(inner[1]) == pytest.approx(20.0) and float(
        leg_lengths(offset_route(wp, -10.0))[1]
    ) == pytest.approx(60.0)


def test_random_routes_follow_the_documented_distribution():
    wp, last = random_routes(torch.Generator().manual_seed(3), 400)
    assert wp.shape == (400, 7, 2) and set(last.tolist()) == {1, 2, 3, 4, 5}  # 2-6 legs
    for i in range(400):
        n = int(last[i]) + 1
        lengths = leg_lengths(wp[i, : n + 1])
        assert float(lengths.min()) >= 30.0 and float(lengths.max()) <= 150.0
        if n > 1:
            assert float(turn_angles(wp[i, : n + 1]).abs().max()) <= math.radians(150.0) + 1e-9
    again, _ = random_routes(torch.Generator().manual_seed(3), 400)
    assert torch.equal(wp, again)


def test_two_waypoint_route_reproduces_paper_pf(compose_eval, tmp_path):
    from usv_marl.evaluate import run

    pf = run(compose_eval("scenario=paper_pf", "guidance=ilos"), tmp_path / "pf")
    route = run(
        compose_eval(
            "scenario=route",
            "guidance=ilos",
            "scenario.route.waypoints=[[0,0],[100,0]]",
            "scenario.duration=60",
        ),
        tmp_path / "route",
    )
    assert not route["route_completed"] and route["legs_reached"] == 1
    for k, v in pf.items():
        if k not in ("config", "scenario"):
            assert route[k] == v, k


@pytest.mark.parametrize(
    "override, key",
    [
        ("scenario.route.waypoints=[[0,0]]", "scenario.route.waypoints"),
        ("scenario.route.waypoints=[[0,0],[50,0],[50,0]]", "scenario.route.waypoints[2]"),
        ("scenario.route.waypoints=[[0,0],[50,nan]]", "scenario.route.waypoints[1]"),
        ("scenario.route.acceptance_radius=0", "scenario.route.acceptance_radius"),
        (
            "scenario.route.acceptance_radius=31",
            "scenario.route.acceptance_radius",
        ),  # the shortest leg is 60 m
        ("scenario.route.switching=nope", "scenario.route.switching"),
    ],
)
def test_bad_route_is_one_line_naming_the_key(override, key, compose_eval, tmp_path):
    from usv_marl.evaluate import run

    with pytest.raises(ConfigError) as err:
        run(compose_eval("scenario=route", override), tmp_path)
    msg = str(err.value)
    assert msg.startswith(key + ":") and "\n" not in msg, msg


@pytest.mark.parametrize(
    "override, key",
    [
        ("scenario.route.acceptance_radius=-1", "scenario.route.acceptance_radius"),
        ("scenario.follower_turn_speed.speed=-1", "scenario.follower_turn_speed.speed"),
        ("scenario.turn_speed.after=nan", "scenario.turn_speed.after"),
    ],
)
def test_bad_survey_value_names_the_key(override, key, compose_eval, tmp_path):
    from usv_marl.evaluate import run

    enable = f"{key.rsplit('.', 1)[0]}.enabled=true" if "turn_speed" in key else "seed=0"
    with pytest.raises(ConfigError, match=rf"^{key}:"):
        run(compose_eval("scenario=survey", override, enable), tmp_path)


def test_survey_metrics_on_a_known_series():

    from usv_marl.formation import survey_metrics

    dt, T = 0.05, 4000
    t = np.arange(T) * dt
    leg = np.zeros((T, 2), int)
    leg[t >= 100.0] = 1  # the leader switches at 100 s (one turn)
    alpha = np.zeros((T, 1))
    alpha[t < 10.0] = math.radians(5.0)  # forms at 10 s
    # out in the turn, back 12 s after the switch
    alpha[(t >= 95.0) & (t < 112.0)] = math.radians(8.0)
    s = {
        "t": t,
        "leg": leg,
        "completed": (t >= 190.0)[:, None].repeat(2, 1),
        "alpha_e": alpha,
        "y_e": np.zeros((T, 2)),
    }
    m = survey_metrics(s, dt, np.array([math.pi / 2]))
    f = m["followers"][0]
    assert f["formed_at_s"] == pytest.approx(10.0)
    assert f["turn_recovery_s"] == [pytest.approx(12.0)]
    assert f["max_alpha_error_in_turns_deg"] == pytest.approx(8.0)
    # out 17 of the 180 s from 10 to 190
    assert f["formation_kept_fraction"] == pytest.approx(1 - 17.0 / 180.0, abs=1e-3)
    assert m["route_completed"] and m["route_time_s"] == pytest.approx(190.0)


def test_envs_draw_a_random_route_per_episode_and_switch_legs():
    from pettingzoo.test import parallel_api_test

    from usv_marl.envs import usv_fleet_v0
    from usv_marl.envs.fleet import FleetConfig, FleetTask

    parallel_api_test(usv_fleet_v0.parallel_env(random_route={}), num_cycles=50)
    task = FleetTask(FleetConfig(random_route={"legs": [3, 3]}, num_followers=1), num_envs=2)
    task.reset(seed=0)
    first = task.scen.waypoints.clone()
    assert first.shape == (2, 2, 4, 2) and bool((task.scen.last_leg == 2).all())
    task.reset(seed=1)
    assert not torch.equal(first, task.scen.waypoints)
    # on a fixed route, a vessel on the line at speed switches at the circle; its X_PF is then the new leg's
    cfg = FleetConfig(
        route=[[0.0, 0.0], [12.0, 0.0], [12.0, 50.0]],
        num_followers=0,
        initial_y_e=0.0,
        initial_u=1.0,
        disturbance=False,
        uncertainty=False,
    )
    task = FleetTask(cfg)
    task.reset()
    for k in range(200):
        x_before = float(task.core.state.x[0, 0])
        out = task.step(torch.zeros(1, 1))
        if int(task.carry.leg[0, 0]) == 1:
            break
    # the first step that ends inside the circle
    assert x_before < 7.0 <= float(task.core.state.x[0, 0])
    assert (k + 1) * 0.05 == pytest.approx(7.0, abs=1.0)  # (12 - 5) m at about 1 m/s
    x_e, y_e = float(out.obs_pf[0, 0, 4]), float(out.obs_pf[0, 0, 2])
    # 5 m to starboard of the east leg
    assert x_e == pytest.approx(-50.0, abs=0.5) and y_e == pytest.approx(5.0, abs=0.5)


def test_torchrl_env_with_random_routes_passes_check_env_specs():
    from torchrl.envs.utils import check_env_specs

    from usv_marl.envs.torchrl_env import UsvFleetEnv

    check_env_specs(UsvFleetEnv(num_envs=4, random_route={}))
    check_env_specs(
        UsvFleetEnv(
            num_envs=4, task="formation", random_route={"max_turn_deg": 90, "leg_length": [60, 150]}
        )
    )


def test_random_route_too_sharp_for_the_formation_is_one_line():
    from usv_marl.envs.fleet import FleetConfig

    with pytest.raises(
        ValueError, match=r"^random_route: with followers 10 m off the route, turns up to 150 deg"
    ):
        FleetConfig(task="formation", random_route={})
    with pytest.raises(ValueError, match=r"^route and random_route: set one of"):
        FleetConfig(route=[[0, 0], [50, 0]], random_route={})
    with pytest.raises(ValueError, match=r"^route.waypoints\[1\]: equals waypoint 0"):
        FleetConfig(route=[[0, 0], [0, 0]])


def test_outer_corners_are_cut_by_a_chord_and_inner_ones_kept():
    from usv_marl.route import cut_outer_corners, route_length

    wp = as_waypoints(lawnmower(4, 150.0, 40.0), dtype=F64)  # turns: +90, +90, -90, -90, +90, +90
    last = torch.tensor(6)
    for off in (10.0, -10.0):
        base = offset_route(wp, off)
        cut, n = cut_outer_corners(base, torch.tensor(off, dtype=F64), last, 15.0)
        # the follower is outside a turn to starboard when it is to port (offset < 0)
        outer = [k for k, a in enumerate(turn_angles(wp).tolist(), 1) if a * off < 0]
        assert len(outer) == (2 if off > 0 else 4)
        assert int(n) == 6 + len(outer) and cut.shape == (14, 2)
        pts = cut[: int(n) + 2]
        kept = [p.tolist() for p in pts]
        for k in range(1, 7):
            p = base[k]
            if k in outer:  # gone, replaced by two points 15 m from it on its two legs
                assert p.tolist() not in kept
                d = (pts - p).norm(dim=-1)
                assert int((torch.isclose(d, torch.tensor(15.0, dtype=F64))).sum()) >= 2
            else:
                assert p.tolist() in kept
        # each cut 90 deg corner: two 45 deg turns, and (2 - sqrt 2) 15 m less to run
        turns = turn_angles(pts).abs()
        assert torch.allclose(
            torch.sort(turns).values,
            torch.tensor(
                [math.pi / 4] * 2 * len(outer) + [math.pi / 2] * (6 - len(outer)), dtype=F64
            ),
            atol=1e-9,
        )
        saved = route_length(base.tolist()) - route_length(pts.tolist())
        assert saved == pytest.approx(len(outer) * (2 - math.sqrt(2)) * 15.0, abs=1e-6)
        # the unused tail continues the last leg
        tail = cut[int(n) + 1 :]
        assert torch.allclose(
            turn_angles(cut[int(n) :]), torch.zeros(tail.shape[0] - 1, dtype=F64), atol=1e-9
        )
    # the leader (offset 0) and a cut of 0 keep the route as it is
    same, n = cut_outer_corners(wp, torch.tensor(0.0, dtype=F64), last, 15.0)
    assert int(n) == 6 and torch.equal(same[:8], wp)
    assert cut_outer_corners(wp, torch.tensor(-10.0, dtype=F64), last, 0.0)[0] is wp


def test_the_envs_fly_the_cut_route_and_a_bad_cut_is_one_line(compose_eval, tmp_path):
    from usv_marl.envs.fleet import FleetConfig, FleetTask
    from usv_marl.evaluate import run

    cfg = FleetConfig(task="formation", route=lawnmower(4, 150.0, 40.0), follower_corner_cut=15.0)
    task = FleetTask(cfg)
    task.reset()
    assert task.scen.last_leg[0].tolist() == [6, 8, 10]  # 2 and 4 outer corners cut
    # follower 1's first leg ends 15 m before its corner (160, -10): it switches there
    assert task.scen.waypoints[0, 2, 1].tolist() == pytest.approx([145.0, -10.0], abs=1e-4)
    for override, key in (
        ("scenario.follower_corner_cut=-1", "scenario.follower_corner_cut: must be"),
        ("scenario.follower_corner_cut=30", "scenario.follower_corner_cut: 30 m leaves leg"),
    ):
        with pytest.raises(ConfigError) as err:
            run(compose_eval("scenario=survey", override), tmp_path)
        assert str(err.value).startswith(key) and "\n" not in str(err.value), err.value
    with pytest.raises(
        ValueError, match=r"^follower_corner_cut: cuts the corners of a fixed route"
    ):
        FleetConfig(task="formation", random_route={"max_turn_deg": 90}, follower_corner_cut=5.0)


def test_the_speed_caps_near_turns_act_in_their_windows_only():
    """turn_speed sets the leader's u_c, and follower_turn_speed caps each follower's u_d,
    within `before` m of the end of a leg that is not the route's last and `after` m of the
    start of one that is not the first; elsewhere the commands are untouched."""
    from usv_marl.envs.fleet import FleetConfig, FleetTask

    route = [[0.0, 0.0], [50.0, 0.0], [50.0, 50.0]]
    task = FleetTask(
        FleetConfig(
            task="formation",
            num_followers=1,
            followers=[{"offset": 0.0, "alpha_d_deg": 135.0, "start_along": 0.0}],
            route=route,
            acceptance_radius=5.0,
            turn_speed={"speed": 0.4, "before": 6.0, "after": 3.0},
            follower_turn_speed={"speed": 0.7, "before": 6.0, "after": 3.0},
            disturbance=False,
            uncertainty=False,
            max_steps=10,
        ),
        num_envs=4,
    )
    # env 0: mid-leg; env 1: 5 m before the corner; env 2: 8 m before it; env 3: inside the
    # corner's circle, so on the second leg from the second step, 2 m from its start
    x = torch.tensor([[20.0, 10.0], [45.0, 45.0], [42.0, 42.0], [50.0, 50.0]])
    y = torch.tensor([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [2.0, 2.0]])
    psi = torch.tensor([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [math.pi / 2, math.pi / 2]])
    task.reset_to((x, y, psi), torch.tensor(route), 1, 1.0, velocity=(0.5, 0.0, 0.0))
    action = torch.tensor([[0.0, 2.0]] * 4)
    task.step(action)
    u_d = task.last_command
    torch.testing.assert_close(u_d[:3, 0], torch.tensor([1.0, 0.4, 1.0]))
    torch.testing.assert_close(u_d[:3, 1], torch.tensor([2.0, 0.7, 2.0]))
    task.step(action)
    assert task.carry.leg[3].tolist() == [1, 1]
    torch.testing.assert_close(task.last_command[3], torch.tensor([0.4, 0.7]))
    with pytest.raises(ValueError, match="follower_turn_speed must be"):
        FleetConfig(task="formation", route=route, follower_turn_speed={"speed": -1.0})
    # on one segment, or in path following, there is no turn: one line, not a silent no-op
    window = {"speed": 0.5, "before": 1.0, "after": 1.0}
    for bad in (
        dict(task="formation", turn_speed=window),
        dict(task="formation", follower_speed_projection=True),
        dict(task="path_following", route=route, follower_turn_speed=window),
    ):
        with pytest.raises(ValueError, match="acts on the formation task on a route"):
            FleetConfig(**bad)


def test_a_follower_off_the_leaders_leg_direction_projects_its_speed_correction():
    """follower_speed_projection: on a leg at angle d to the leader's current leg a follower's
    u_d is u_c + (u_d' - u_c) cos d (clamped to [0, u_max]); on a parallel leg it is the FACN's
    u_d' itself. Three followers on legs at 0, 60 and 90 deg to the leader's; then at 180 deg."""
    from usv_marl.envs.fleet import FleetConfig, FleetTask

    lead = [[0.0, 0.0], [100.0, 0.0], [100.0, 100.0]]
    slots = [{"offset": 0.0, "alpha_d_deg": a, "start_along": 0.0} for a in (90.0, -90.0, 135.0)]

    def task(on):
        return FleetTask(
            FleetConfig(
                task="formation",
                num_followers=3,
                followers=slots,
                route=lead,
                follower_speed_projection=on,
                disturbance=False,
                uncertainty=False,
                max_steps=10,
            ),
            num_envs=2,
        )

    c60, s60 = math.cos(math.radians(60.0)), math.sin(math.radians(60.0))
    routes = torch.tensor(
        [
            lead,
            [[0.0, 20.0], [100.0, 20.0], [100.0, 120.0]],  # parallel
            [[0.0, -20.0], [100.0 * c60, -20.0 + 100.0 * s60], [0.0, 200.0]],  # 60 deg
            [[10.0, -40.0], [10.0, 60.0], [110.0, 60.0]],  # 90 deg
        ]
    )
    x = torch.tensor([[10.0, 10.0, 5.0 * c60, 10.0]] * 2)
    y = torch.tensor([[0.0, 20.0, -20.0 + 5.0 * s60, -30.0]] * 2)
    psi = torch.tensor([[0.0, 0.0, math.radians(60.0), math.pi / 2]] * 2)
    action = torch.tensor([[0.0, 1.8, 1.8, 1.8], [0.0, 0.2, 0.2, 0.2]])
    u_d = {}
    for on in (False, True):
        t = task(on)
        t.reset_to((x, y, psi), routes, 1, 1.0, velocity=(1.0, 0.0, 0.0))
        t.step(action)
        u_d[on] = t.last_command
    torch.testing.assert_close(u_d[False][:, 1:], action[:, 1:])
    want = torch.tensor([[1.8, 1.0 + 0.8 * 0.5, 1.0], [0.2, 1.0 - 0.8 * 0.5, 1.0]])
    torch.testing.assert_close(u_d[True][:, 1:], want)
    # a leg against the leader's: the correction's sign flips (2 u_c - u_d', clamped at 0)
    back = routes.clone()
    back[1] = torch.tensor([[100.0, 20.0], [0.0, 20.0], [0.0, 120.0]])
    psi_back = psi.clone()
    psi_back[:, 1] = math.pi  # follower 1 runs its reversed leg
    t = task(True)
    t.reset_to((x, y, psi_back), back, 1, 1.0)
    t.step(action)
    torch.testing.assert_close(t.last_command[:, 1], torch.tensor([0.2, 1.8]))
    with pytest.raises(ValueError, match="follower_speed_projection must be true or false"):
        FleetConfig(task="formation", route=lead, follower_speed_projection=1)

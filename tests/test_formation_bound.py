"""The idealised survey (usv_marl/formation_bound.py) against the catch-up it must reproduce
analytically, on a route of one 90 deg turn."""

import math

import pytest
import torch

from usv_marl.config import VesselConfig
from usv_marl.formation_bound import ideal_survey
from usv_marl.vessel import CyberShip2

D, R, U_C = 10.0, 5.0, 1.0  # abeam offset, acceptance radius, leader speed


@pytest.fixture(scope="module")
def one_turn():
    u_max = CyberShip2().steady_surge_speed(VesselConfig().tau_u_max)
    # north 100 m, then a turn to starboard (east) for 100 m; follower 0 to starboard (inner),
    # follower 1 to port (outer), both abeam
    m = ideal_survey(
        [[0.0, 0.0], [100.0, 0.0], [100.0, 100.0]], [D, -D], [90.0, -90.0], U_C, u_max, R
    )
    return m, u_max


def test_the_thrust_limited_top_speed():
    """d11(u) u = tau_u_max at the steady surge speed (1.63 m/s for CyberShip II at 30 N)."""
    p, tau = CyberShip2(), VesselConfig().tau_u_max
    u = p.steady_surge_speed(tau)
    assert u == pytest.approx(1.628, abs=1e-3)
    assert float(p.d11(torch.tensor(u, dtype=torch.float64))) * u == pytest.approx(tau, rel=1e-9)


def test_recovery_after_the_turn_is_the_analytic_catch_up(one_turn):
    """The leader switches legs R before the corner (t = 95 s); the desired bearing turns by
    90 deg. The inner follower waits at its corner until the leader is D along the new leg:
    back within 2 deg after R + D - D tan 2 deg = 14.65 s (at u_c = 1 m/s). The outer one's
    desired point is R + 2 D ahead of it along its route at the switch, still for R / u_c and
    then moving at u_c: it gains u_max - u_c and is back within 2 deg after
    (2 D - D tan 2 deg) / (u_max - u_c) = 31.3 s."""
    m, u_max = one_turn
    tol = D * math.tan(math.radians(2.0))
    assert m["leader_switch_times_s"] == pytest.approx([(100.0 - R) / U_C], abs=0.06)
    inner, outer = (f["turn_recovery_s"][0] for f in m["followers"])
    assert inner == pytest.approx((R + D - tol) / U_C, abs=0.15)
    assert outer == pytest.approx((2 * D - tol) / (u_max - U_C), abs=0.15)
    # out of formation only through that catch-up: from the switch to the recovery, of the
    # route's 195 s (completed R before the last waypoint)
    assert m["route_time_s"] == pytest.approx(195.0, abs=0.06)
    kept = m["followers"][1]["formation_kept_fraction"]
    assert kept == pytest.approx(1.0 - outer / 195.0, abs=0.002)


def test_a_free_follower_cuts_the_corner_but_no_faster_than_an_intercept(one_turn):
    """With ``free`` the followers go straight at their desired points. The outer one then
    recovers sooner than on its route, but never sooner than the earliest straight-line
    intercept at u_max of its desired point (from (95, -10) at the switch: (105 + t, 0) while
    the leader reaches the corner, then (110, t - 5)), less the 2 deg band at D."""
    route_m, u_max = one_turn
    m = ideal_survey(
        [[0.0, 0.0], [100.0, 0.0], [100.0, 100.0]],
        [D, -D],
        [90.0, -90.0],
        U_C,
        u_max,
        R,
        free=True,
    )
    free_outer = m["followers"][1]["turn_recovery_s"][0]
    band = D * math.tan(math.radians(2.0))

    def desired(t):
        return (105.0 + t, 0.0) if t <= R / U_C else (110.0, U_C * t - R)

    intercept = next(
        t / 100
        for t in range(1, 10000)
        if math.dist(desired(t / 100), (95.0, -D)) - band <= u_max * t / 100
    )
    assert intercept - 0.05 <= free_outer < route_m["followers"][1]["turn_recovery_s"][0] - 5.0
    assert (
        m["followers"][1]["formation_kept_fraction"]
        > route_m["followers"][1]["formation_kept_fraction"]
    )


@pytest.mark.parametrize("cut", [5.0, 10.0])
def test_a_cut_outer_corner_shortens_the_catch_up_by_what_it_saves(one_turn, cut):
    """With the outer corner cut by c (``route.cut_outer_corners``), the outer follower has
    (2 - sqrt 2) c less to run: back after (2 D - (2 - sqrt 2) c - D tan 2 deg) / (u_max - u_c).
    The inner follower's corner is kept, and so is its recovery."""
    route_m, u_max = one_turn
    m = ideal_survey(
        [[0.0, 0.0], [100.0, 0.0], [100.0, 100.0]], [D, -D], [90.0, -90.0], U_C, u_max, R, cut=cut
    )
    tol = D * math.tan(math.radians(2.0))
    inner, outer = (f["turn_recovery_s"][0] for f in m["followers"])
    assert outer == pytest.approx(
        (2 * D - (2 - math.sqrt(2)) * cut - tol) / (u_max - U_C), abs=0.15
    )
    assert inner == route_m["followers"][0]["turn_recovery_s"][0]

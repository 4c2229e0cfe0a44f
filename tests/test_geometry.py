"""Geometry of Fig. 2 and the formation sign rule (docs/model.md, "Geometry")."""

import math

import numpy as np
import torch

from usv_marl.config import (
    ControllerConfig,
    GuidanceConfig,
    SimConfig,
    UncertaintyConfig,
    VesselConfig,
)
from usv_marl.geometry import bearing_errors, offset_path, path_angle, path_errors
from usv_marl.guidance import make_guidance
from usv_marl.rollout import BaselineGuidance, Plant, simulate_pf
from usv_marl.vessel import VesselState

F64 = torch.float64


def _state(x, y, psi, u=0.0, v=0.0, r=0.0):
    return VesselState(*(torch.tensor([float(a)], dtype=F64) for a in (x, y, psi, u, v, r)))


def test_path_errors_known_values():
    end = torch.tensor([[100.0, 0.0]], dtype=F64)
    g = path_angle(torch.tensor([[0.0, 0.0]], dtype=F64), end)
    e = path_errors(_state(20.0, -10.0, 0.0, u=1.0), end, g)
    assert float(e.x_e) == -80.0 and float(e.y_e) == -10.0  # measured from the end point, port < 0
    assert float(e.x_e_dot) == 1.0 and float(e.y_e_dot) == 0.0
    # a path towards the east: starboard of it is south (x < 0)
    end = torch.tensor([[0.0, 50.0]], dtype=F64)
    g = path_angle(torch.tensor([[0.0, 0.0]], dtype=F64), end)
    e = path_errors(_state(-3.0, 10.0, math.pi / 2, v=0.5), end, g)
    assert math.isclose(float(g), math.pi / 2)
    assert math.isclose(float(e.y_e), 3.0) and math.isclose(float(e.x_e), -40.0)
    assert math.isclose(float(e.psi_e), 0.0, abs_tol=1e-12)
    assert math.isclose(float(e.y_e_dot), 0.5, abs_tol=1e-12)  # sway to starboard


def test_psi_e_is_wrapped():
    end = torch.tensor([[-100.0, 0.0]], dtype=F64)  # path to the south: gamma_p = pi
    g = path_angle(torch.zeros(1, 2, dtype=F64), end)
    e = path_errors(_state(0, 0, -math.pi + 0.1), end, g)
    assert math.isclose(float(e.psi_e), -0.1, abs_tol=1e-9)


def test_offset_path_is_to_starboard():
    s, e = offset_path(torch.tensor([0.0, 0.0]), torch.tensor([100.0, 0.0]), 10.0)
    assert torch.allclose(s, torch.tensor([0.0, 10.0])) and torch.allclose(
        e, torch.tensor([100.0, 10.0])
    )


def test_alpha_e_positive_when_ahead_on_both_sides_and_derivative():
    g = torch.tensor([0.3], dtype=F64)
    leader = _state(0.0, 0.0, 0.3, u=1.0)
    for alpha_d in (math.radians(90), math.radians(-90), math.radians(135), math.radians(-45)):
        ang = 0.3 + alpha_d
        slot = (10 * math.cos(ang), 10 * math.sin(ang))
        ahead = (slot[0] + 2 * math.cos(0.3), slot[1] + 2 * math.sin(0.3))
        b_slot = bearing_errors(leader, _state(*slot, 0.3), torch.tensor([alpha_d], dtype=F64), g)
        b_ahead = bearing_errors(leader, _state(*ahead, 0.3), torch.tensor([alpha_d], dtype=F64), g)
        assert abs(float(b_slot.alpha_e)) < 1e-12
        assert float(b_ahead.alpha_e) > 0, alpha_d
    # alpha_e_dot against a finite difference of alpha_e
    ad = torch.tensor([math.radians(-90)], dtype=F64)
    f = lambda t: _state(
        5 + 0.7 * t,
        -8 + 0.2 * t,
        0.4,
        u=math.hypot(0.7, 0.2) * 0 + 0.7 * math.cos(0.4) + 0.2 * math.sin(0.4),
        v=-0.7 * math.sin(0.4) + 0.2 * math.cos(0.4),
    )
    L = lambda t: _state(1.0 * t, 0.0, 0.0, u=1.0)
    h = 1e-6
    fd = (
        float(bearing_errors(L(h), f(h), ad, g).alpha_e)
        - float(bearing_errors(L(-h), f(-h), ad, g).alpha_e)
    ) / (2 * h)
    assert math.isclose(float(bearing_errors(L(0), f(0), ad, g).alpha_e_dot), fd, rel_tol=1e-6)


def test_rotating_path_and_pose_leaves_y_e_unchanged():
    """With omega(t) off (it is fixed in the earth frame), the closed loop is rotation invariant."""
    angles = torch.tensor([0.0, 0.3, 1.0, 2.5, -2.0, math.pi], dtype=F64)

    plant = Plant(
        VesselConfig(), ControllerConfig(), SimConfig(dtype="float64"), None, UncertaintyConfig()
    )
    c, s = torch.cos(angles), torch.sin(angles)
    rot = lambda x, y: (c * x - s * y, s * x + c * y)
    start = torch.stack(rot(torch.tensor(5.0, dtype=F64), torch.tensor(3.0, dtype=F64)), -1)
    end = torch.stack(rot(torch.tensor(105.0, dtype=F64), torch.tensor(3.0, dtype=F64)), -1)
    x0, y0 = rot(torch.tensor(0.0, dtype=F64), torch.tensor(-8.0, dtype=F64))
    pose = (x0, y0, angles + 0.2)
    out = simulate_pf(
        plant,
        BaselineGuidance(make_guidance(GuidanceConfig(name="los"))),
        start,
        end,
        pose,
        1.0,
        30.0,
    )
    y_e = out["y_e"]
    assert np.abs(y_e - y_e[:, :1]).max() < 1e-8
    # and it did converge towards the path
    assert abs(y_e[0, 0] - (-11.0)) < 1e-9 and abs(y_e[-1, 0]) < 3.0

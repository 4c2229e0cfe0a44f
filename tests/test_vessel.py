"""Physics of eq. (1) against analytic results and an independent integration."""

import numpy as np
import pytest
import torch

from usv_marl.disturbance import ExternalForces, omega_earth
from usv_marl.vessel import CyberShip2, VesselState, integrate, kinetic_energy

P = CyberShip2()
F64 = torch.float64


def _run(s, tau_u, tau_r, T, dt=0.05, ext=None, method="rk4", substeps=1):
    t = torch.zeros_like(s.u)
    for k in range(int(round(T / dt))):
        s = integrate(P, s, t + k * dt, dt, tau_u, tau_r, ext, substeps, method)
    return s


@pytest.mark.parametrize("T", [2.0, 7.9, 20.0])
def test_constant_thrust_reaches_analytic_steady_surge(T):
    s = VesselState.zeros((1,), dtype=F64)
    tau = torch.full((1,), T, dtype=F64)
    s = _run(s, tau, torch.zeros(1, dtype=F64), 120.0)
    u_ss = P.steady_surge_speed(T)
    # the bisection solves d11(u) u = T
    assert abs(float(P.d11(torch.tensor(u_ss, dtype=F64))) * u_ss - T) < 1e-9
    assert abs(float(s.u) - u_ss) / u_ss < 0.005
    assert abs(float(s.v)) < 1e-12 and abs(float(s.r)) < 1e-12  # pure surge stays pure surge


def test_zero_input_stays_at_rest():
    s = VesselState.zeros((4,), dtype=F64)
    z = torch.zeros(4, dtype=F64)
    s = _run(s, z, z, 10.0)
    assert all(float(a.abs().max()) == 0.0 for a in s)


def test_kinetic_energy_decays_without_input():
    """dT/dt = -nu^T D(nu) nu (C is skew-symmetric, M symmetric). CyberShip II's D is not
    symmetric (d23 != d32) and not positive definite at low speed, so T may rise briefly
    in coupled sway-yaw motion; it never exceeds its initial value and decays to rest.
    In pure surge D reduces to d11 > 0 and the decay is strictly monotonic."""
    g = torch.Generator().manual_seed(0)
    s0 = VesselState(
        *(torch.zeros(16, dtype=F64) for _ in range(3)),
        torch.rand(16, generator=g, dtype=F64) * 2 - 0.5,
        torch.rand(16, generator=g, dtype=F64) - 0.5,
        torch.rand(16, generator=g, dtype=F64) - 0.5,
    )
    s0 = VesselState(
        *s0[:3],
        torch.cat([s0.u[:8], s0.u[8:]]),
        torch.cat([torch.zeros(8, dtype=F64), s0.v[8:]]),
        torch.cat([torch.zeros(8, dtype=F64), s0.r[8:]]),
    )  # first 8: pure surge
    z = torch.zeros(16, dtype=F64)
    s, E = s0, [kinetic_energy(P, s0)]
    for k in range(1200):  # 60 s: low-speed surge damping has a time constant of m11 / -X_u = 36 s
        s = integrate(P, s, k * 0.05, 0.05, z, z)
        E.append(kinetic_energy(P, s))
    E = torch.stack(E)
    assert bool((E[1:, :8] < E[:-1, :8]).all())  # pure surge: strictly decreasing
    assert bool((E[0] + 1e-12 >= E).all())  # never above the initial energy
    assert bool((E[-1] < 0.1 * E[0]).all())  # and decays towards rest


def _matrix_model_rhs(eta, nu, tau, t, disturbance=True, uncertainty=True):
    """Independent reference: eq. (1) in matrix form with numpy (M, C(nu), D(nu))."""
    u, v, r = nu
    m11, m22, m23, m33 = P.m11, P.m22, P.m23, P.m33
    M = np.array([[m11, 0, 0], [0, m22, m23], [0, P.m32, m33]])
    c13 = -(m22 * v + m23 * r)
    C = np.array([[0, 0, c13], [0, 0, m11 * u], [-c13, -m11 * u, 0]])
    D = np.array(
        [
            [-P.X_u - P.X_uu * abs(u) - P.X_uuu * u * u, 0, 0],
            [
                0,
                -P.Y_v - P.Y_vv * abs(v) - P.Y_rv * abs(r),
                -P.Y_r - P.Y_vr * abs(v) - P.Y_rr * abs(r),
            ],
            [
                0,
                -P.N_v - P.N_vv * abs(v) - P.N_rv * abs(r),
                -P.N_r - P.N_vr * abs(v) - P.N_rr * abs(r),
            ],
        ]
    )
    psi = eta[2]
    J = np.array([[np.cos(psi), -np.sin(psi), 0], [np.sin(psi), np.cos(psi), 0], [0, 0, 1]])
    d = np.zeros(3)
    if disturbance:
        w_n, w_e = (float(a) for a in omega_earth(torch.tensor(t, dtype=F64)))
        d += J.T @ np.array([w_n, w_e, 0.0])
    if uncertainty:
        d += np.array([0.8, 0.2 * r * r, 0.2 * u * u + np.sin(v) + 0.1 * v * r])
    nu_dot = np.linalg.solve(M, np.array([tau[0], 0.0, tau[1]]) + d - C @ nu - D @ nu)
    return J @ nu, nu_dot


def test_constant_inputs_match_independent_fine_step_integration():
    tau = (20.0, 1.2)
    # reference: fine-step RK4 (h = 1 ms) of the matrix form, float64
    eta, nu, h = np.array([1.0, -2.0, 0.3]), np.array([0.2, 0.0, 0.0]), 0.001
    for k in range(int(20.0 / h)):
        t = k * h
        f = lambda e, n, tt: _matrix_model_rhs(e, n, tau, tt)
        a1, b1 = f(eta, nu, t)
        a2, b2 = f(eta + 0.5 * h * a1, nu + 0.5 * h * b1, t + 0.5 * h)
        a3, b3 = f(eta + 0.5 * h * a2, nu + 0.5 * h * b2, t + 0.5 * h)
        a4, b4 = f(eta + h * a3, nu + h * b3, t + h)
        eta = eta + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
        nu = nu + h / 6 * (b1 + 2 * b2 + 2 * b3 + b4)
    s = VesselState(*(torch.tensor([a], dtype=F64) for a in (1.0, -2.0, 0.3, 0.2, 0.0, 0.0)))
    s = _run(
        s,
        torch.tensor([tau[0]], dtype=F64),
        torch.tensor([tau[1]], dtype=F64),
        20.0,
        ext=ExternalForces(),
    )
    ours = np.array([float(a) for a in s])
    ref = np.concatenate([eta, nu])
    assert np.allclose(ours, ref, rtol=1e-5, atol=1e-5), (ours, ref)


def test_euler_with_substeps_converges_to_rk4():
    s0 = VesselState(*(torch.tensor([a], dtype=F64) for a in (0.0, 0.0, 0.0, 0.5, 0.1, 0.1)))
    tu, tr = torch.tensor([15.0], dtype=F64), torch.tensor([0.5], dtype=F64)
    ref = _run(s0, tu, tr, 5.0, ext=ExternalForces())
    errs = []
    for n in (1, 10):
        e = _run(s0, tu, tr, 5.0, ext=ExternalForces(), method="euler", substeps=n)
        errs.append(max(abs(float(a - b)) for a, b in zip(e, ref)))
    assert errs[1] < errs[0] / 5


def test_batch_equals_one_by_one():
    g = torch.Generator().manual_seed(1)
    B = 5
    s = VesselState(*(torch.rand(B, generator=g, dtype=F64) for _ in range(6)))
    tu = torch.rand(B, generator=g, dtype=F64) * 30
    tr = torch.rand(B, generator=g, dtype=F64) * 4 - 2
    ext = ExternalForces()
    batch = _run(s, tu, tr, 3.0, ext=ext)
    for i in range(B):
        one = _run(
            VesselState(*(a[i : i + 1] for a in s)), tu[i : i + 1], tr[i : i + 1], 3.0, ext=ext
        )
        for a, b in zip(one, batch):
            assert float((a[0] - b[i]).abs()) < 1e-12


def test_float32_and_float64_agree():
    s64 = VesselState(*(torch.tensor([a], dtype=F64) for a in (0.0, 0.0, 0.2, 0.3, 0.0, 0.0)))
    s32 = VesselState(*(a.float() for a in s64))
    a = _run(
        s64,
        torch.tensor([12.0], dtype=F64),
        torch.tensor([0.3], dtype=F64),
        10.0,
        ext=ExternalForces(),
    )
    b = _run(s32, torch.tensor([12.0]), torch.tensor([0.3]), 10.0, ext=ExternalForces())
    assert max(abs(float(x) - float(y)) for x, y in zip(a, b)) < 1e-3

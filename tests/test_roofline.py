"""usv_marl/roofline.py: the work of one vehicle-step, counted on the traced core step."""

import pytest

from usv_marl.bench import _bench_core
from usv_marl.config import ControllerConfig
from usv_marl.roofline import account, step_work


def test_the_work_of_a_vehicle_step_is_counted_on_the_core_step():
    """Bytes: every input and output once. In: the state (6), the RBF state (W1 and W3 of
    ``nodes`` each, beta1, beta3, u_f, r_f), t, the phase offset and the two commands; out: the
    state, the RBF state, the four torques, and one finite flag for the batch. The
    transcendentals are at least the RBF's one exp per node (eq. (4)'s S(Z))."""
    batch, nodes = 64, ControllerConfig().nodes
    work = step_work(*_bench_core(batch, False))
    floats_in = 6 + (2 * nodes + 4) + 4
    floats_out = 6 + (2 * nodes + 4) + 4
    assert work["bytes"] == pytest.approx(4 * (floats_in + floats_out) + 1 / batch)
    # sin and cos of the kinematics and the disturbance, and the RBF's exp
    assert work["transcendental"] > nodes
    assert work["ops"] > 10 * work["transcendental"]


def test_the_account_names_the_lower_bound():
    work = {"bytes": 100.0, "ops": 1000.0, "transcendental": 10.0}
    rates = {"triad_GB_per_s": 10.0, "elementwise_ops_per_s": 1e10, "exp_per_s": 1e9}
    a = account(work, rates, measured=2e6)
    assert a["bandwidth_bound"] == pytest.approx(1e8)
    assert a["compute_bound"] == pytest.approx(1 / (1e-7 + 1e-8))
    assert a["bound"] == "compute"
    assert a["measured_fraction_of_bound"] == pytest.approx(2e6 / a["compute_bound"])

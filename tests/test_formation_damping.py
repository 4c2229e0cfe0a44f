"""The damped eq. (5) (not in the letter; docs/model.md, "A damped eq. (5)"): inside the 1 deg
band a follower's u_d also subtracts its along-track speed relative to the leader, read from its
bearing rate as (rho_d / |sin alpha_d|) alpha_e_dot."""

import math

import pytest
import torch

from usv_marl.envs.fleet import FleetConfig, FleetTask
from usv_marl.geometry import bearing_errors, slot_damping_gain
from usv_marl.rewards import formation_speed_command, potential_speed
from usv_marl.vessel import VesselState

D = math.pi / 180


def _state(x, y, u, psi=0.0):
    t = lambda v: torch.tensor([float(v)], dtype=torch.float64)
    return VesselState(t(x), t(y), t(psi), t(u), t(0.0), t(0.0))


@pytest.mark.parametrize(
    "offset,alpha_d_deg", [(10, 90), (-10, -90), (10, 60), (20, 120), (-10, -135)]
)
@pytest.mark.parametrize("v_rel", [0.6, -0.3])
def test_the_gain_turns_the_bearing_rate_into_the_relative_speed(offset, alpha_d_deg, v_rel):
    """Leader and follower on parallel paths (north), the follower at its slot and v_rel faster:
    (rho_d / |sin alpha_d|) alpha_e_dot is v_rel, with its sign (ahead: alpha_e grows)."""
    a = alpha_d_deg * D
    rho = abs(offset) / abs(math.sin(a))
    leader = _state(0.0, 0.0, 1.0)
    follower = _state(rho * math.cos(a), rho * math.sin(a), 1.0 + v_rel)
    be = bearing_errors(leader, follower, torch.tensor([a], dtype=torch.float64), torch.zeros(1))
    assert float(be.alpha_e) == pytest.approx(0.0, abs=1e-12)  # at the slot
    k = slot_damping_gain(offset, alpha_d_deg)
    assert k == pytest.approx(rho / abs(math.sin(a)))
    assert k * float(be.alpha_e_dot) == pytest.approx(v_rel, rel=1e-9)


def test_a_slot_on_the_leaders_line_has_no_gain():
    assert slot_damping_gain(0.0, 180.0) == 0.0


def test_damping_acts_inside_the_band_only():
    a = torch.tensor([0.5 * D, 2.0 * D])
    u_drl, u_c, damp = (
        torch.tensor([1.7, 1.7]),
        torch.tensor([1.0, 1.0]),
        torch.tensor([-0.4, -0.4]),
    )
    u = formation_speed_command(a, u_drl, u_c, damp)
    assert u[0] == pytest.approx(1.0 + float(potential_speed(a[:1])) - 0.4)
    assert u[1] == pytest.approx(1.7)  # outside: the FACN's
    assert torch.equal(
        formation_speed_command(a, u_drl, u_c, None), formation_speed_command(a, u_drl, u_c)
    )


def _fleet(damping: bool, v_f: float):
    """u_d of two followers 0.5 deg behind their 90 deg slots (10 m to each side of a leader
    heading north at 1 m/s), each moving v_f, while the FACN asks for 2 m/s."""
    cfg = FleetConfig(
        task="formation", num_followers=2, potential_field=True, potential_damping=damping
    )
    task = FleetTask(cfg, num_envs=1)
    back = 10.0 * math.tan(0.5 * D)  # m along track
    y = torch.tensor([[0.0, 10.0, -10.0]])
    x = torch.tensor([[0.0, -back, -back]])
    path = torch.tensor([[[0.0, 0.0], [200.0, 0.0]]]) + torch.stack(
        (torch.zeros_like(y), y), -1
    ).reshape(1, 3, 1, 2)
    u = torch.tensor([[1.0, v_f, v_f]])
    task.reset_to((x, y, torch.zeros_like(x)), path, 0, 1.0, velocity=(u, 0.0, 0.0))
    task.step(torch.full((1, 3), 2.0, dtype=task.dtype))
    return task.last_command[0, 1:]


def test_a_follower_closing_fast_inside_the_band_is_told_to_ease_off():
    """0.6 m/s faster than the leader, 0.5 deg behind: the letter's eq. (5) says speed up, the
    damped one subtracts the 0.6 m/s closing speed."""
    letter, damped = _fleet(False, 1.6), _fleet(True, 1.6)
    assert bool((letter > 1.0).all())  # u_c + zeta_u(-0.5 deg) > u_c
    assert torch.allclose(damped, letter - 0.6, atol=0.01)  # 0.5 deg off the slot: not exact


def test_damping_needs_the_potential_field():
    with pytest.raises(ValueError, match="potential_damping"):
        FleetConfig(task="formation", num_followers=2, potential_damping=True)
    with pytest.raises(ValueError, match="potential_damping"):
        FleetConfig(task="path_following", potential_field=True, potential_damping=True)


def test_formation_episodes_summary_counts_settling_and_exits():
    """Three follower-episodes at dt = 1 s: one enters at 2 s and stays; one enters, leaves
    and re-enters for good at 5 s (one exit); one never settles."""
    import numpy as np

    from usv_marl.metrics import formation_episodes_summary

    deg = [
        [5, 0.5, 0.5, 0.5, 0.5, 0.5],
        [5, 0.5, 2.0, 2.0, 0.5, 0.5],
        [5, 3.0, 0.5, 3.0, 3.0, 3.0],
    ]
    alpha = np.radians(np.array(deg, dtype=float)).T[:, :, None]  # (T, E, N) = (6, 3, 1)
    s = formation_episodes_summary(alpha, 1.0, settle_by=5.0)
    assert s["follower_episodes"] == 3 and s["settled"] == 2
    assert s["settle_time_median_s"] == pytest.approx(3.5)  # settled at 2 s and 5 s
    assert s["band_exits"] == 2  # the second leaves once, the third leaves once
    assert formation_episodes_summary(alpha, 1.0, settle_by=4.0)["settled"] == 1


def test_the_damped_law_holds_training_episodes_with_fewer_band_exits():
    """The shipped pair on 32 held-out episodes of its training distribution (rule DAMP's judge,
    smaller): every follower-episode settles under both laws, the damped one leaves its band
    far less often (measured on an AMD EPYC host: 10 exits against 0; 128 episodes, 52 against 4)."""
    from hydra import initialize_config_dir

    from tests.conftest import CONF_DIR
    from usv_marl.metrics import formation_episodes_summary
    from usv_marl.provenance import REPO_ROOT
    from usv_marl.studies import formation_episodes

    pf, facn = (str(REPO_ROOT / "usv_marl/pretrained" / f) for f in ("pfacn.pt", "facn.pt"))
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        letter, damped = (
            formation_episodes_summary(
                formation_episodes(
                    pf, facn, 32, 777, True, d, ("+experiment=guided", "sim.compile=false")
                ),
                0.05,
            )
            for d in (False, True)
        )
    assert letter["settled"] == damped["settled"] == 64
    assert letter["band_exits"] > 0 and damped["band_exits"] * 3 <= letter["band_exits"]

"""Course-based LOS (guidance=clos): its law, and what it does on paper_pf against LOS and ALOS."""

import math

import pytest
import torch

from usv_marl.evaluate import run
from usv_marl.geometry import PathErrors
from usv_marl.guidance import CLOS, LOS, HeadingToYawRate, init_guidance_state
from usv_marl.vessel import VesselState


def _errors(y_e, psi_e, y_e_dot, x_e_dot):
    t = lambda v: torch.tensor([float(v)])
    return PathErrors(t(-50.0), t(y_e), t(psi_e), t(x_e_dot), t(y_e_dot), t(0.0))


def _vessel(psi):
    z = torch.zeros(1)
    return VesselState(z, z, torch.tensor([float(psi)]), z, z, z)


def test_clos_is_the_static_course_law():
    """r_d = sat(k_chi (-atan(y_e / Delta) - atan2(y_e_dot, |x_e_dot|)), +-r_max), whatever psi is."""
    law = CLOS(HeadingToYawRate(r_max=0.5), delta=5.0, k_chi=1.0, course_lead=0.0)
    st = init_guidance_state((1,))
    end, gp = torch.zeros(1, 2), torch.zeros(1)
    for y_e, ye_dot, xe_dot, psi in [
        (2.0, 0.1, 1.0, 0.3),
        (-1.0, -0.2, -0.8, -0.7),
        (0.0, 0.05, 1.2, 0.2),
    ]:
        r_d, _ = law.step(st, _errors(y_e, -psi, ye_dot, xe_dot), _vessel(psi), gp, end, 0.05)
        want = max(-0.5, min(0.5, -math.atan(y_e / 5.0) - math.atan2(ye_dot, abs(xe_dot))))
        assert float(r_d) == pytest.approx(want, abs=1e-6)
    # on the path and moving along it under a current that turns the bow 15 deg off the path
    # (the crab angle), CLOS commands nothing; plain LOS turns the bow back to the path, off the line
    on_path = _errors(0.0, math.radians(-15.0), 0.0, 1.0)
    crabbed = _vessel(math.radians(15.0))
    r_clos, _ = law.step(st, on_path, crabbed, gp, end, 0.05)
    r_los, _ = LOS(HeadingToYawRate(r_max=0.5), delta=5.0).step(st, on_path, crabbed, gp, end, 0.05)
    assert float(r_clos) == 0.0 and float(r_los) < -0.2


def test_the_course_lead_feeds_back_the_course_predicted_by_the_yaw_rate():
    """guidance.course_lead T_c: r_d = sat(k_chi (chi_d - (chi_e + T_c r))), r = -psi_e_dot; at
    zero yaw rate (a steady state) it is CLOS's command, so it adds no offset."""
    h = HeadingToYawRate(r_max=0.5)
    clos = CLOS(h, delta=5.0, k_chi=1.0, course_lead=0.0)
    lead = CLOS(h, delta=5.0, k_chi=1.0, course_lead=0.75)
    st, end, gp = init_guidance_state((1,)), torch.zeros(1, 2), torch.zeros(1)

    def r(law, y_e, ye_dot, xe_dot, psi_e_dot):
        e = _errors(y_e, 0.2, ye_dot, xe_dot)._replace(psi_e_dot=torch.tensor([psi_e_dot]))
        return float(law.step(st, e, None, gp, end, 0.05)[0])

    for y_e, ye_dot, xe_dot in [(2.0, 0.1, 1.0), (0.0, 0.05, 1.2), (-1.0, -0.2, -0.8)]:
        assert r(lead, y_e, ye_dot, xe_dot, 0.0) == r(clos, y_e, ye_dot, xe_dot, 0.0)
    # turning to port at r = -0.3 rad/s (psi_e_dot = +0.3): the course is predicted 0.225 rad
    # further to port, so the law asks for less port turn than CLOS does
    want = -math.atan(2.0 / 5.0) - (math.atan2(0.1, 1.0) - 0.75 * 0.3)
    assert r(lead, 2.0, 0.1, 1.0, 0.3) == pytest.approx(want, abs=1e-6)
    assert r(lead, 2.0, 0.1, 1.0, 0.3) > r(clos, 2.0, 0.1, 1.0, 0.3)


@pytest.fixture(scope="module")
def paper_pf(tmp_path_factory):
    from hydra import compose, initialize_config_dir

    from tests.conftest import CONF_DIR

    def _e(*ov):
        with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
            return run(
                compose("evaluate", overrides=[*ov, "scenario=paper_pf", "figures=false"]),
                tmp_path_factory.mktemp("e"),
            )

    return _e


def test_clos_holds_the_path_under_the_current_where_los_keeps_an_offset(paper_pf):
    """Untuned (Delta = 5 m, k_chi = 1): 0.11 m after 25 s on paper_pf, against LOS's 0.82 m and
    ALOS's 0.34 m (docs/model.md), and it settles at 1.3 m/s too."""
    clos = paper_pf("guidance=clos")
    assert clos["cross_track_rmse_after_25s"] < 0.15
    assert (
        clos["cross_track_rmse_after_25s"]
        < 0.5 * paper_pf("guidance=alos")["cross_track_rmse_after_25s"]
    )
    assert paper_pf("guidance=los")["cross_track_rmse_after_25s"] > 0.5
    fast = paper_pf("guidance=clos", "scenario.speed=1.3")
    assert fast["cross_track_rmse_after_25s"] < 0.25 and fast["settling_time_s"] is not None


def test_the_course_lead_damps_the_capture_and_the_oscillation_on_the_path(tmp_path):
    """paper_pf starts 10 m off the path, parallel to it: CLOS turns in at r_max, its course
    overshoots through the sway lag and it counter-steers to -0.33 rad/s; on the path it swings
    with the current (total variation of r_d 2.37 in all). With a lead of 0.75 s it counter-steers
    to about -0.21 rad/s, its total variation is 1.48, and it tracks as closely (0.104 m after
    25 s against 0.110 m)."""
    import numpy as np
    from hydra import compose, initialize_config_dir

    from tests.conftest import CONF_DIR

    def capture(*ov):
        with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
            cfg = compose(
                "evaluate", overrides=["guidance=clos", *ov, "scenario=paper_pf", "figures=false"]
            )
        d = tmp_path / str(len(ov))
        m = run(cfg, d)
        s = np.load(d / "timeseries.npz")
        t, r_d = s["t"], s["r_d"].reshape(len(s["t"]), -1)[:, 0]
        return m, float(r_d[t < 15.0].min())

    clos, clos_min = capture()
    lead, lead_min = capture("guidance.course_lead=0.75")
    assert clos_min < -0.3 and lead_min > -0.25
    assert lead["command_total_variation"] < 0.7 * clos["command_total_variation"]
    assert lead["settling_time_s"] is not None
    assert lead["cross_track_rmse_after_25s"] < 0.15

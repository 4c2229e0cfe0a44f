"""Low-level controllers against tracking bounds (eqs. (3)-(4))."""

import numpy as np
import pytest
import torch

from usv_marl.config import ControllerConfig, SimConfig, UncertaintyConfig, VesselConfig
from usv_marl.core import make_core
from usv_marl.evaluate import run


@pytest.fixture(scope="module")
def paper_runs(tmp_path_factory):
    from hydra import compose, initialize_config_dir

    from tests.conftest import CONF_DIR

    out = {}
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        for name, ov in {
            "rbf": [],
            "no_adapt": ["controller.adapt=false"],
            "pid": ["controller=pid"],
        }.items():
            cfg = compose("evaluate", overrides=ov + ["figures=false", "guidance=los"])
            out[name] = run(cfg, tmp_path_factory.mktemp(name))
    return out


def test_rbf_tracks_commands_on_paper_pf(paper_runs):
    m = paper_runs["rbf"]
    assert m["surge_error_rmse"] <= 0.02
    assert m["yaw_rate_error_rmse"] <= 0.05
    assert m["weight_norm_max"] < 2.0  # bounded (Fig. 3(d)); about 0.5 here


def test_adaptation_matters(paper_runs):
    a, b = paper_runs["rbf"], paper_runs["no_adapt"]
    assert b["surge_error_rmse"] > 20 * a["surge_error_rmse"]  # measured: about 250x
    assert b["yaw_rate_error_rmse"] > 1.3 * a["yaw_rate_error_rmse"]  # measured: about 1.8x
    assert b["weight_norm_max"] == 0.0


def test_pid_runs_through_the_same_interface(paper_runs):
    m = paper_runs["pid"]
    assert m["weight_norm_max"] is None
    assert m["surge_error_rmse"] < 0.05 and m["yaw_rate_error_rmse"] < 0.05


def _saturation_run(mode: str, mu: float = 20.0):
    """u_d = 1.5 m/s for 20 s against a 15 N thrust limit (1.29 m/s is the most it can
    reach), then u_d = 0.8 m/s, which needs about 6 N: the limit no longer binds."""
    cc = ControllerConfig(mu_u=mu, mu_r=mu, adaptation_error=mode)
    core = make_core(
        VesselConfig(tau_u_max=15.0),
        cc,
        SimConfig(dtype="float64"),
        (1,),
        None,
        UncertaintyConfig(),
    )
    core.reset(0.0, 0.0, 0.0)
    u, cmd, w = [], [], []
    for k in range(1200):
        info = core.step(1.5 if k < 400 else 0.8, 0.0)
        u.append(float(core.state.u))
        cmd.append(float(info.tau_u_cmd))
        w.append(float(core.ctrl.W1.norm()))
    return np.array(u), np.array(cmd), np.array(w)


def test_no_windup_under_tight_thrust_limit():
    u, cmd, w = _saturation_run("compensated")
    t = np.arange(1, 1201) * 0.05
    assert abs(u[399] - 1.2884) < 0.01  # saturated: the speed at which d11(u) u + bias = 15 N
    assert np.abs(cmd).max() < 6 * 15.0  # bounded: the largest command is the first one
    assert np.abs(cmd[200:400]).max() < 3 * 15.0  # and it does not grow while saturated
    assert w.max() < 10.0
    recovered = t[400 + np.argmax(np.abs(u[400:] - 0.8) < 0.02)]
    assert recovered - 20.0 < 3.0  # measured: 1.3 s
    assert np.abs(u[t >= 30] - 0.8).max() < 0.005


def test_eq4_as_printed_winds_up_which_is_why_compensated_is_default():
    u_c, cmd_c, _ = _saturation_run("compensated")
    u_t, cmd_t, w_t = _saturation_run("tracking")
    assert np.abs(cmd_t).max() > 5 * np.abs(cmd_c).max()
    assert w_t.max() > 20.0
    t = np.arange(1, 1201) * 0.05
    assert np.abs(u_t[t >= 30] - 0.8).max() > 10 * np.abs(u_c[t >= 30] - 0.8).max()


def test_controller_state_resets_per_vehicle():
    core = make_core(
        VesselConfig(), ControllerConfig(), SimConfig(), (3,), None, UncertaintyConfig()
    )
    core.reset(0.0, 0.0, 0.0)
    for _ in range(50):
        core.step(1.0, 0.1)
    assert bool((core.ctrl.W1.norm(dim=0) > 0).all())
    core.reset(0.0, 0.0, 0.0, mask=torch.tensor([False, True, False]))
    n = core.ctrl.W1.norm(dim=0)
    assert n[1] == 0 and n[0] > 0 and n[2] > 0
    assert core.t[1] == 0 and core.t[0] > 0

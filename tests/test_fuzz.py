"""Fuzz tests of the public surface: whatever a user passes, a run ends in finite metrics or in
one line naming what is wrong, never in a traceback, a NaN in a written file, or a hang."""

import json
import math
import re
import tempfile
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from tests.conftest import CONF_DIR

NAN, INF = float("nan"), float("inf")
# a config key as the one-line errors name it: sim.dt, scenario.initial_pose, controller.K3, ...
KEY = re.compile(r"\b(sim|scenario|controller|guidance|vessel)\.[A-Za-z_0-9]+")


# every key the fuzz draws: values in range, and values that are not
GOOD = {
    "sim.dt": st.floats(0.02, 0.1),
    "sim.substeps": st.integers(1, 3),
    "sim.method": st.sampled_from(["rk4", "euler"]),
    "scenario.speed": st.floats(0.0, 2.0),
    "scenario.duration": st.floats(0.0, 4.0),
    "scenario.initial_pose": st.lists(st.floats(-40, 40), min_size=3, max_size=3),
    "scenario.disturbance.scale": st.floats(0.0, 5.0),
    "scenario.uncertainty.scale": st.floats(0.0, 5.0),
    "controller.K1": st.floats(0.5, 10.0),
    "controller.K3": st.floats(1.0, 40.0),
    "controller.gamma1": st.floats(0.0, 20.0),
    "controller.filter_T_r": st.floats(0.02, 1.0),
    "guidance": st.sampled_from(["los", "ilos", "alos", "plos", "clos", "ddpg"]),
    "guidance.delta": st.floats(0.5, 20.0),
    "guidance.r_max": st.floats(0.05, 1.0),
}
NON_FINITE = st.sampled_from([NAN, INF, -INF])
BAD = {
    "sim.dt": st.sampled_from([-0.05, 0.0, 0.105, 0.2, 10.0, NAN, INF]),
    "sim.substeps": st.integers(-1, 0),
    "sim.method": st.just("midpoint"),
    "scenario.speed": st.one_of(NON_FINITE, st.just(-1.0)),
    "scenario.duration": st.sampled_from([-1.0, 0.0, 0.01, NAN]),
    "scenario.initial_pose": st.one_of(
        st.lists(st.floats(-40, 40), max_size=2), st.just([0.0, NAN, 0.0])
    ),
    "scenario.disturbance.scale": st.one_of(NON_FINITE, st.just(-1.0)),
    "scenario.uncertainty.scale": st.one_of(NON_FINITE, st.just(-1.0)),
    "controller.K1": st.one_of(NON_FINITE, st.just(0.0), st.just(-1.0)),
    "controller.K3": st.one_of(NON_FINITE, st.just(0.0), st.just(400.0)),
    "controller.gamma1": st.one_of(NON_FINITE, st.just(-1.0)),
    "controller.filter_T_r": st.one_of(NON_FINITE, st.just(-0.1), st.just(0.0)),
    # given as guidance.name=nope (guidance=nope is Hydra's own list of options)
    "guidance": st.just("nope"),
    "guidance.delta": st.one_of(NON_FINITE, st.just(0.0)),
    "guidance.r_max": st.one_of(NON_FINITE, st.just(0.0)),
}


@st.composite
def overrides(draw) -> dict:
    """Up to six keys; none, one or two of them out of range."""
    keys = draw(st.lists(st.sampled_from(sorted(GOOD)), unique=True, max_size=6))
    n_bad = min(len(keys), draw(st.sampled_from([0, 0, 0, 1, 1, 2])))
    bad = set(draw(st.permutations(keys))[:n_bad]) if keys else set()
    return {k: draw(BAD[k] if k in bad else GOOD[k]) for k in keys}


OVERRIDES = overrides()


def _override(k, v) -> str:
    if k == "guidance" and v == "nope":
        return "guidance.name=nope"
    if isinstance(v, list):
        return f"{k}=[{','.join(repr(float(x)) for x in v)}]"
    return f"{k}={v}"


@settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(OVERRIDES)
def test_evaluate_ends_in_finite_metrics_or_one_line_naming_a_key(capsys, draw):
    from hydra import compose, initialize_config_dir

    from usv_marl.evaluate import job

    # the shortest scenarios keep each draw under a second; guidance goes first (a group)
    ov = [_override(k, v) for k, v in sorted(draw.items(), key=lambda kv: kv[0] != "guidance")]
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(
            "evaluate", overrides=["scenario.duration=3", *ov, "figures=false", "threads=1"]
        )
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "run"
        capsys.readouterr()
        try:
            metrics = job(cfg, out)
        except SystemExit as e:
            err = capsys.readouterr().err.strip().splitlines()
            assert e.code in (2, 3), (ov, e.code)
            assert len(err) == 1 and KEY.search(err[0]), (ov, err)
            assert not (out / "metrics.json").exists(), ov
            return
        written = json.loads(
            (out / "metrics.json").read_text(),
            parse_constant=lambda c: pytest.fail(f"{c} in metrics.json: {ov}"),
        )
        for k, v in written.items():
            if isinstance(v, float):
                assert math.isfinite(v), (ov, k, v)
        assert metrics["duration_s"] > 0


ACTION = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.lists(st.floats(-1, 1), min_size=0, max_size=3),
    st.sampled_from([None, "0.1", 1j, True, np.int64(0), np.array([[0.1]]), {"a": 1}]),
)


@settings(max_examples=80, deadline=None, derandomize=True)
@given(st.lists(ACTION, min_size=3, max_size=3))
def test_pettingzoo_step_takes_a_valid_action_or_names_the_agent(actions):
    from usv_marl.envs import usv_fleet_v0

    env = _pz_env()
    env.reset(seed=0)
    acts = dict(zip(env.agents, actions))
    try:
        obs, rew, *_ = env.step(acts)
    except ValueError as e:
        assert len(str(e).splitlines()) == 1 and any(a in str(e) for a in env.possible_agents), str(
            e
        )
        return
    assert all(np.isfinite(o).all() for o in obs.values()) and all(
        math.isfinite(r) for r in rew.values()
    )
    assert usv_fleet_v0 is not None


_PZ = {}


def _pz_env():
    from usv_marl.envs import usv_fleet_v0

    if "env" not in _PZ:
        _PZ["env"] = usv_fleet_v0.parallel_env(task="formation", num_followers=2, max_steps=50)
    return _PZ["env"]


TENSOR = st.tuples(  # mostly the right shape and a real dtype, so that the values get checked too
    st.sampled_from([(4, 1, 1)] * 4 + [(4, 1), (4, 2, 1), (3, 1, 1), (1,)]),
    st.sampled_from(
        [torch.float32] * 3 + [torch.float64, torch.int64, torch.bool, torch.complex64]
    ),
    st.sampled_from([0.1, NAN, INF, 5.0, -0.3]),
)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(TENSOR, TENSOR)
def test_torchrl_step_takes_a_valid_action_or_names_the_group(leader, follower):
    from tensordict import TensorDict

    env = _trl_env()
    td = env.reset()
    for g, (shape, dtype, value) in (("leader", leader), ("follower", follower)):
        n = env.groups[g]
        # the group's own width
        shape = (*shape[:1], n, *shape[2:]) if len(shape) > 1 and shape[1] == 1 else shape
        x = torch.full(shape, value, dtype=torch.float64)
        x = x > 0 if dtype == torch.bool else x.to(dtype)
        try:  # any shape the tensordict holds, as a user may build it (one it refuses never reaches the env)
            td[g] = TensorDict({**td[g].exclude("action").to_dict(), "action": x}, batch_size=[])
        except RuntimeError:
            assume(False)
    try:
        out = env.step(td)
    except ValueError as e:
        assert len(str(e).splitlines()) == 1 and ("leader" in str(e) or "follower" in str(e)), str(
            e
        )
        return
    for g in ("leader", "follower"):
        assert torch.isfinite(out["next", g, "observation"]).all()


_TRL = {}


def _trl_env():
    from usv_marl.envs import UsvFleetEnv

    if "env" not in _TRL:
        _TRL["env"] = UsvFleetEnv(
            num_envs=4, task="formation", num_followers=2, max_steps=50, seed=0
        )
    return _TRL["env"]

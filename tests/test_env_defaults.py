"""The envs as a user gets them: the step compiled by default, equal to the eager step, a
compile that fails falling back to eager with one warning line, and a device that is not
there failing with one line naming the key. (The rest of the suite runs the envs eagerly:
tests/conftest.py.)"""

import logging

import numpy as np
import pytest
import torch

from usv_marl.compilation import Compiled, Traced
from usv_marl.config import ConfigError, SimConfig
from usv_marl.envs import usv_fleet_v0
from usv_marl.envs.torchrl_env import UsvFleetEnv


def test_the_envs_compile_their_step_by_default(shipped_env_defaults):
    """No speed flag: both envs compile; a ``sim`` dict that leaves ``compile`` out keeps it;
    ``sim={"compile": False}`` and a SimConfig passed whole (training's, evaluation's) are
    used as given. (Building compiles nothing yet: both compile at the first step.) The step is
    traced (compilation.Traced) unless the heading policy is a module, whose weights may change:
    that one stays behind Dynamo's guards (compilation.Compiled)."""
    assert isinstance(usv_fleet_v0.parallel_env().task._step_fn, Traced)
    assert isinstance(UsvFleetEnv(num_envs=2).task._step_fn, Traced)
    env = usv_fleet_v0.parallel_env(sim={"dtype": "float64"})
    assert isinstance(env.task._step_fn, Traced) and env.task.dtype == torch.float64
    pfacn = torch.nn.Linear(6, 1)
    env = usv_fleet_v0.parallel_env(task="formation", heading_policy=lambda e: pfacn(e.y_e))
    assert isinstance(env.task._step_fn, Compiled)
    for off in (
        usv_fleet_v0.parallel_env(sim={"compile": False}),
        usv_fleet_v0.parallel_env(sim=SimConfig()),
    ):
        assert not isinstance(off.task._step_fn, (Compiled, Traced))


def _rollout(env, steps: int = 30):
    obs, _ = env.reset(seed=4)
    rng = np.random.default_rng(0)
    seen = [obs]
    for _ in range(steps):
        act = {a: rng.uniform(0.0, 2.0, size=(1,)).astype(np.float32) for a in env.agents}
        seen += list(env.step(act)[:2])
    return seen


@pytest.mark.slow
def test_the_default_compiled_env_passes_the_api_test_and_matches_eager(shipped_env_defaults):
    """PettingZoo's parallel API test on the default (compiled) env, then the same random
    episode through it and through the eager env: observations and rewards agree to float
    tolerance (the two paths differ only in the order of float operations). A second env of
    the same config loads the first one's compiled step from the cache (no trace) and runs
    the same episode bit for bit."""
    from pettingzoo.test import parallel_api_test

    kw = dict(task="formation", num_followers=2, max_steps=200)
    fast = usv_fleet_v0.parallel_env(**kw)
    parallel_api_test(fast, num_cycles=100)
    assert not fast.task._step_fn.fell_back
    eager = usv_fleet_v0.parallel_env(**kw, sim={"compile": False})
    got = _rollout(fast)
    for a, b in zip(got, _rollout(eager), strict=True):
        for name in b:
            np.testing.assert_allclose(a[name], b[name], rtol=1e-4, atol=1e-4)
    again = usv_fleet_v0.parallel_env(**kw)
    for a, b in zip(_rollout(again), got, strict=True):
        for name in b:
            np.testing.assert_array_equal(a[name], b[name])
    assert (again.task._step_fn.traces, again.task._step_fn.loads) == (0, 1)


def test_a_failing_compile_falls_back_to_eager_with_one_line(
    shipped_env_defaults, monkeypatch, caplog, tmp_path
):
    """A compile that fails (here: as with no working C++ compiler, in a cache that holds no
    package yet) warns once, in one line that names sim.compile, and the env runs on eagerly
    with the eager results."""

    def no_compiler(fn, **options):
        def broken(*args, **kwargs):
            raise RuntimeError("InvalidCxxCompiler: No working C++ compiler found\n(traceback)")

        return broken

    def no_compiler_standalone(gm, *example, **options):
        raise RuntimeError("InvalidCxxCompiler: No working C++ compiler found\n(traceback)")

    monkeypatch.setattr(torch, "compile", no_compiler)
    monkeypatch.setattr(torch._inductor, "standalone_compile", no_compiler_standalone)
    monkeypatch.setattr(torch._inductor, "aoti_compile_and_package", no_compiler_standalone)
    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", str(tmp_path))
    env = usv_fleet_v0.parallel_env(task="formation", num_followers=2)
    with caplog.at_level(logging.WARNING, logger="usv_marl"):
        got = _rollout(env, 5)
    (rec,) = caplog.records
    msg = rec.getMessage()
    assert "sim.compile=true: torch.compile failed" in msg and "\n" not in msg
    assert "InvalidCxxCompiler" in msg and env.task._step_fn.fell_back
    ref = _rollout(
        usv_fleet_v0.parallel_env(task="formation", num_followers=2, sim={"compile": False}), 5
    )
    for a, b in zip(got, ref, strict=True):
        for name in b:
            np.testing.assert_array_equal(a[name], b[name])


def test_an_error_of_the_caller_is_not_taken_for_a_failed_compile():
    """What the eager function raises too is the caller's error: it propagates unchanged and
    the compiled path stays in use."""

    def needs_positive(x):
        if not bool((x > 0).all()):
            raise ValueError("x must be > 0")
        return x * 2

    f = Compiled(needs_positive, "test.compile", backend="eager")
    assert torch.equal(f(torch.ones(3)), torch.full((3,), 2.0))
    with pytest.raises(ValueError, match="x must be > 0"):
        f(-torch.ones(3))
    assert not f.fell_back


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has CUDA")
def test_a_cuda_device_without_cuda_fails_with_one_line_naming_the_key():
    with pytest.raises(ConfigError, match=r"^sim\.device: 'cuda' asked for") as e:
        usv_fleet_v0.parallel_env(sim={"device": "cuda"})
    assert "\n" not in str(e.value)
    with pytest.raises(ConfigError, match=r"^device: 'cuda:1' asked for"):
        UsvFleetEnv(device="cuda:1")

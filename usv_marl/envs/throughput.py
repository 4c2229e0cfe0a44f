"""Throughput of the environments (called from the main benchmark).

``bench_envs()`` returns one dict per measurement:

- ``pettingzoo_env_steps_per_s``: the PettingZoo env, formation task, 1 leader + 2 followers,
  full physics (RBF controllers, disturbance, uncertainty, RK4), random actions sampled
  up front, for ``sim.compile`` False and True;
- ``torchrl_env_agent_steps_per_s``: ``UsvFleetEnv`` (same task) at E = 1, 256, 4096,
  a manual ``env.step`` / ``step_mdp`` loop of random actions, agent-steps/s = E * 3 * steps/s.
"""

from __future__ import annotations

import time

import numpy as np
import torch


def pettingzoo_rate(steps: int, compile_: bool, check_finite: bool = True) -> dict:
    from usv_marl.envs import usv_fleet_v0

    env = usv_fleet_v0.parallel_env(
        task="formation",
        num_followers=2,
        max_steps=10**9,
        sim={"compile": compile_, "check_finite": check_finite},
    )
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    acts = rng.uniform(0.0, 2.0, size=(steps + 50, 3, 1)).astype(np.float32)
    names = env.possible_agents
    for k in range(50):  # warm-up (compiles when asked)
        env.step({a: acts[k, i] for i, a in enumerate(names)})
    env.reset(seed=0)
    t0 = time.perf_counter()
    n = 0
    for k in range(steps):
        if not env.agents:
            env.reset()
        env.step({a: acts[k, i] for i, a in enumerate(env.agents)})
        n += 1
    dt = time.perf_counter() - t0
    return {
        "name": "pettingzoo_env_steps_per_s",
        "value": n / dt,
        "unit": "env-steps/s",
        "agents": 3,
        "compile": compile_,
    }


def torchrl_rate(
    num_envs: int, steps: int, compile_: bool, device: str = "cpu", check_finite: bool = True
) -> dict:
    from torchrl.envs.utils import step_mdp

    from usv_marl.envs.torchrl_env import UsvFleetEnv

    env = UsvFleetEnv(
        num_envs=num_envs,
        task="formation",
        num_followers=2,
        device=device,
        max_steps=600,
        sim={"compile": compile_, "check_finite": check_finite},
        action_out_of_bounds="clip",
    )
    env.set_seed(0)
    td = env.reset()
    acts = [env.full_action_spec.rand() for _ in range(8)]
    for k in range(20):
        td.update(acts[k % 8])
        td = step_mdp(env.step(td))
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    t0 = time.perf_counter()
    for k in range(steps):
        td.update(acts[k % 8])
        td = env.step_and_maybe_reset(td)[1]
    if device.startswith("cuda"):
        torch.cuda.synchronize()
    dt = time.perf_counter() - t0
    return {
        "name": "torchrl_env_agent_steps_per_s",
        "value": num_envs * 3 * steps / dt,
        "unit": "agent-steps/s",
        "num_envs": num_envs,
        "agents": 3,
        "compile": compile_,
        "device": device,
    }


def bench_envs(
    sizes=(1, 256, 4096),
    pz_steps: int = 3000,
    device: str = "cpu",
    compile_modes=(False, True),
    quick: bool = False,
) -> list[dict]:
    """``quick``: a fifth of the steps (for a smoke run; the figures are noisier)."""
    div = 5 if quick else 1
    out = []
    for c in compile_modes:
        out.append(
            pettingzoo_rate(max((pz_steps if c else max(pz_steps // 5, 200)) // div, 100), c)
        )
    for c in compile_modes:
        for e in sizes:
            steps = 1000 if e <= 1 else (300 if e <= 256 else 100)
            out.append(torchrl_rate(e, max(steps // div, 20), c, device))
    return out


if __name__ == "__main__":
    import json

    for r in bench_envs():
        print(json.dumps(r))

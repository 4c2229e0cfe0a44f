"""Throughput of the environments, beside anchor envs measured in the same run (called from
the main benchmark, ``python -m usv_marl.bench --only envs``).

``bench_envs()`` returns one dict per figure. Every row of ours names the arguments it ran
with: ``"config": "default"`` for the envs as a user gets them (``parallel_env(...)``,
``UsvFleetEnv(...)`` with no speed flags: the step compiled, ``ENV_SIM_DEFAULTS``), or the
``sim`` options it set (``{"sim": {"compile": False}}``: the eager step). The default rows
also carry the Inductor settings their step was built with on this machine
(``"codegen_options"``: ``compilation.codegen_options()``), so figures of different CPUs say
how each was compiled.

- ``pettingzoo_env_steps_per_s``: the PettingZoo env, formation task, 1 leader + 2 followers,
  full physics (RBF controllers, disturbance, uncertainty, RK4), random actions drawn up
  front, steady state (after a warm-up that compiles);
- ``torchrl_env_agent_steps_per_s``: ``UsvFleetEnv`` (same task) at E = 1, 256, 4096, a
  ``step_and_maybe_reset`` loop of random actions; agent-steps/s = E * 3 * steps/s;
- ``pettingzoo_env_startup``: in a fresh process, the time from ``parallel_env()`` to the end
  of the first step with an empty compile cache (cold) and again with the cache it left
  (warm), and env-steps/s over the first 10k steps with that start-up counted;
- the anchors, when ``pip install -e ".[bench]"`` brought them: MPE2's ``simple_spread_v4``
  and ``simple_formation_v2`` (continuous actions) env-steps/s through the same PettingZoo
  parallel API, and VMAS's ``simple_spread`` agent-steps/s at 1 and 4096 envs on the CPU.
  Our default rows then carry ``ratio_vs_<anchor>``.

Every steady row is the best of ``rounds`` (5) measurements, taken in turn with every other
row's, so that a drift of the host's speed during the run does not skew the ratios; a
measurement at 4096 envs is 300 steps (at least 0.5 s for either env).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
import torch

DEFAULT = "default"
EAGER = {"sim": {"compile": False}}


def _options(config) -> dict:
    return {} if config == DEFAULT else dict(config)


def pettingzoo_runner(config=DEFAULT):
    """``run(steps) -> row``: steady env-steps/s of one PettingZoo env built with ``config``
    (see the module doc), warmed up (compiled) once, re-measured on every call."""
    from usv_marl.envs import usv_fleet_v0

    env = usv_fleet_v0.parallel_env(
        task="formation", num_followers=2, max_steps=10**9, **_options(config)
    )
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    acts = rng.uniform(0.0, 2.0, size=(4096, 3, 1)).astype(np.float32)
    names = env.possible_agents
    for k in range(50):  # warm-up (compiles by default)
        env.step({a: acts[k, i] for i, a in enumerate(names)})

    def run(steps: int) -> dict:
        env.reset(seed=0)
        t0 = time.perf_counter()
        for k in range(steps):
            if not env.agents:
                env.reset()
            env.step({a: acts[k % 4096, i] for i, a in enumerate(env.agents)})
        dt = time.perf_counter() - t0
        return {
            "name": "pettingzoo_env_steps_per_s",
            "value": steps / dt,
            "unit": "env-steps/s",
            "agents": 3,
            "config": config,
        }

    return run


def pettingzoo_rate(steps: int, config=DEFAULT) -> dict:
    """One measurement of ``pettingzoo_runner(config)``."""
    return pettingzoo_runner(config)(steps)


def torchrl_runner(num_envs: int, config=DEFAULT, device: str = "cpu"):
    """``run(steps) -> row``: steady agent-steps/s of one ``UsvFleetEnv`` built with
    ``config`` (see the module doc), warmed up (compiled) once, re-measured on every call."""
    from usv_marl.envs.torchrl_env import UsvFleetEnv

    env = UsvFleetEnv(
        num_envs=num_envs,
        task="formation",
        num_followers=2,
        device=device,
        max_steps=600,
        action_out_of_bounds="clip",
        **_options(config),
    )
    env.set_seed(0)
    state = {"td": env.reset()}
    acts = [env.full_action_spec.rand() for _ in range(8)]

    def steps_(n: int) -> None:
        td = state["td"]
        for k in range(n):
            td.update(acts[k % 8])
            td = env.step_and_maybe_reset(td)[1]
        state["td"] = td

    steps_(20)  # warm-up (compiles by default)

    def run(steps: int) -> dict:
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        steps_(steps)
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        dt = time.perf_counter() - t0
        return {
            "name": "torchrl_env_agent_steps_per_s",
            "value": num_envs * 3 * steps / dt,
            "unit": "agent-steps/s",
            "num_envs": num_envs,
            "agents": 3,
            "config": config,
            "device": device,
        }

    return run


def torchrl_rate(num_envs: int, steps: int, config=DEFAULT, device: str = "cpu") -> dict:
    """One measurement of ``torchrl_runner(num_envs, config, device)``."""
    return torchrl_runner(num_envs, config, device)(steps)


# what a fresh process runs for the start-up figures: build, reset, first step, then the rest
_STARTUP = """
import json, sys, time
t0 = time.perf_counter()
import numpy as np, torch
torch.set_num_threads({threads})
from usv_marl.envs import usv_fleet_v0
env = usv_fleet_v0.parallel_env(task="formation", num_followers=2, max_steps=10**9)
env.reset(seed=0)
acts = np.random.default_rng(0).uniform(0.0, 2.0, size=({steps}, 3, 1)).astype(np.float32)
t_build = time.perf_counter()
env.step({{a: acts[0, i] for i, a in enumerate(env.agents)}})
t_first = time.perf_counter()
for k in range(1, {steps}):
    if not env.agents:
        env.reset()
    env.step({{a: acts[k, i] for i, a in enumerate(env.agents)}})
t_end = time.perf_counter()
print(json.dumps({{"import_and_build_s": t_build - t0, "first_step_s": t_first - t0,
                   "steps_s": t_end - t0}}))
"""


def pettingzoo_startup(steps: int = 10_000) -> list[dict]:
    """Start-up of the default PettingZoo env in fresh processes, cold then warm (module doc).
    The time counts from the interpreter's start of the script (imports included)."""
    code = _STARTUP.format(threads=torch.get_num_threads(), steps=steps)
    out = []
    with tempfile.TemporaryDirectory(prefix="usv_marl_inductor_") as cache:
        env = {**os.environ, "TORCHINDUCTOR_CACHE_DIR": cache}
        for cache_state in ("cold", "warm"):
            p = subprocess.run(
                [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
            )
            r = json.loads(p.stdout.strip().splitlines()[-1])
            out.append(
                {
                    "name": "pettingzoo_env_startup",
                    "cache": cache_state,
                    "config": DEFAULT,
                    "first_step_s": r["first_step_s"],
                    "import_and_build_s": r["import_and_build_s"],
                    "steps": steps,
                    "value": steps / r["steps_s"],
                    "unit": f"env-steps/s over the first {steps} steps, start-up included",
                }
            )
    return out


# ------------------------------------------------------------------------------ anchors
def _time_steps(step, acts: list, steps: int) -> float:
    """Seconds taken by ``steps`` calls of ``step``, cycling through the prepared ``acts``."""
    t0 = time.perf_counter()
    for k in range(steps):
        step(acts[k % len(acts)])
    return time.perf_counter() - t0


def mpe2_runner(scenario: str):
    """``run(steps) -> row``: steady env-steps/s of an MPE2 scenario (continuous actions),
    through the same PettingZoo parallel API."""
    import importlib

    mod = importlib.import_module(f"mpe2.{scenario}")
    env = mod.parallel_env(continuous_actions=True, max_cycles=10**9)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    spaces = {a: env.action_space(a) for a in env.agents}
    acts = [
        {a: rng.uniform(s.low, s.high).astype(np.float32) for a, s in spaces.items()}
        for _ in range(64)
    ]
    _time_steps(env.step, acts, 50)  # warm-up

    def run(steps: int) -> dict:
        dt = _time_steps(env.step, acts, steps)
        return {
            "name": "anchor_mpe2_env_steps_per_s",
            "scenario": scenario,
            "value": steps / dt,
            "unit": "env-steps/s",
            "agents": len(env.agents),
        }

    return run


def vmas_runner(num_envs: int):
    """``run(steps) -> row``: steady agent-steps/s of VMAS's ``simple_spread`` (continuous
    actions) on the CPU."""
    import vmas

    env = vmas.make_env(
        "simple_spread", num_envs=num_envs, device="cpu", continuous_actions=True, seed=0
    )
    env.reset()
    acts = [[env.get_random_action(a) for a in env.agents] for _ in range(8)]
    _time_steps(env.step, acts, 10)  # warm-up
    n = len(env.agents)

    def run(steps: int) -> dict:
        dt = _time_steps(env.step, acts, steps)
        return {
            "name": "anchor_vmas_agent_steps_per_s",
            "scenario": "simple_spread",
            "num_envs": num_envs,
            "value": num_envs * n * steps / dt,
            "unit": "agent-steps/s",
            "agents": n,
        }

    return run


def anchor_runners() -> tuple[list, list[dict]]:
    """[(runner, steps)] of the anchors that are installed, and one row per missing package
    saying how to get it."""
    runners, missing = [], []
    try:
        import mpe2  # noqa: F401

        runners += [(mpe2_runner(sc), 3000) for sc in ("simple_spread_v4", "simple_formation_v2")]
    except ImportError:
        missing.append(
            {"name": "anchor_mpe2_env_steps_per_s", "skipped": 'pip install -e ".[bench]"'}
        )
    try:
        import vmas  # noqa: F401

        runners += [(vmas_runner(1), 1000), (vmas_runner(4096), 300)]
    except ImportError:
        missing.append(
            {"name": "anchor_vmas_agent_steps_per_s", "skipped": 'pip install -e ".[bench]"'}
        )
    return runners, missing


def _ratios(row: dict, anchor_rows: list[dict]) -> dict:
    """``row`` with its ratio to each matching anchor row (same kind of figure and size)."""
    for a in anchor_rows:
        if "value" not in a:
            continue
        if row["name"] == "pettingzoo_env_steps_per_s" and a["name"].startswith("anchor_mpe2"):
            row[f"ratio_vs_mpe2_{a['scenario']}"] = row["value"] / a["value"]
        if (
            row["name"] == "torchrl_env_agent_steps_per_s"
            and a["name"].startswith("anchor_vmas")
            and a["num_envs"] == row["num_envs"]
        ):
            row["ratio_vs_vmas_simple_spread"] = row["value"] / a["value"]
    return row


def bench_envs(
    sizes=(1, 256, 4096),
    pz_steps: int = 3000,
    device: str = "cpu",
    configs=(DEFAULT, EAGER),
    quick: bool = False,
    startup: bool = True,
    with_anchors: bool = True,
    rounds: int = 5,
) -> list[dict]:
    """Every row above. Each env is built (and compiled) once; then every row, ours and the
    anchors, is measured once per round, in turn, and keeps its best round, so that a host
    whose speed drifts during the run does not skew the ratios. ``quick``: a fifth of the
    steps, one round and no start-up runs (a smoke run; noisier figures)."""
    div, rounds = (5, 1) if quick else (1, rounds)
    runners, out = anchor_runners() if with_anchors else ([], [])
    n_anchor = len(runners)
    for c in configs:
        runners.append((pettingzoo_runner(c), pz_steps if c == DEFAULT else pz_steps // 5))
    for c in configs:
        for e in sizes:
            runners.append((torchrl_runner(e, c, device), 1000 if e <= 1 else 300))
    best: list[dict | None] = [None] * len(runners)
    for _ in range(rounds):
        for i, (run, steps) in enumerate(runners):
            r = run(max(steps // div, 20))
            if best[i] is None or r["value"] > best[i]["value"]:
                best[i] = r
    rows = [{**r, "rounds": rounds} for r in best]
    anchor_rows = rows[:n_anchor]
    out += anchor_rows + [_ratios(r, anchor_rows) for r in rows[n_anchor:]]
    if startup and not quick:
        out += _startup_rows(anchor_rows)
    return [_with_codegen(r) for r in out]


def _startup_rows(anchor_rows: list[dict]) -> list[dict]:
    out = []
    for r in pettingzoo_startup():
        for a in anchor_rows:
            if a.get("scenario") == "simple_spread_v4":
                r["ratio_vs_mpe2_simple_spread_v4"] = r["value"] / a["value"]
        out.append(r)
    return out


def _with_codegen(row: dict) -> dict:
    """A default (compiled) CPU row with the code generation settings of its step."""
    if row.get("config") != DEFAULT or row.get("device", "cpu") != "cpu":
        return row
    from usv_marl.compilation import codegen_options

    return {**row, "codegen_options": codegen_options()}


if __name__ == "__main__":
    for r in bench_envs():
        print(json.dumps(r))

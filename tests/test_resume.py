"""Resumable training and determinism (issue 7).

A short training stage is killed twice part-way (SIGTERM, then SIGINT) and run again each
time; it must end with exactly the metrics of an uninterrupted run of the same seed (the
resume checkpoint holds the networks, target networks, optimisers, exploration state,
replay buffer, n-step window, env state and both RNGs, so the continuation is bit for
bit: the tolerance is zero, only ``wall_s`` and ``time_share`` differ). Same seed and config also give an
identical ``metrics.json`` for a short training run and for an evaluation.
"""

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from usv_marl.agents.checkpoint import CheckpointError, atomic_save, safe_load

ROOT = Path(__file__).resolve().parents[1]
TINY = [
    "+experiment=pf_source",
    "budget.pf_frames=1200",
    "budget.init_random_frames=200",
    "live_eval.points=1",
    "live_eval.gif=false",
    "budget.checkpoint_every_frames=300",
    "budget.updates_per_step=2",
    "budget.num_envs=4",
    "algorithm.hidden=[32,32]",
    "scenario.duration=30",
    "threads=1",
    "progress=false",
    # the stage selects its best policy: validations before and after each interruption
    "curriculum.stages.0.select=best",
    "budget.validation_every_frames=400",
    "budget.validation_episodes=4",
    "env.max_steps=200",
]


def train_cmd(runs: Path, *extra: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "usv_marl.train",
        *TINY,
        f"runs_dir={runs}",
        f"hydra.run.dir={runs}/out",
        *extra,
    ]


def run(cmd):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, env=env, timeout=600)


def stage_metrics(runs: Path) -> dict:
    (f,) = list((runs / "stages").glob("pf_source-*/metrics.json"))
    m = json.loads(f.read_text())
    m.pop("wall_s"), m.pop("time_share")  # wall-clock, and its shares: the only things that differ
    return m


def same(a: dict, b: dict) -> bool:
    def eq(x, y):
        return x == y or (
            isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y)
        )

    return a.keys() == b.keys() and all(eq(a[k], b[k]) for k in a)


def interrupt(cmd, runs: Path, sig: int) -> subprocess.CompletedProcess:
    """Start a run, wait for its next resume checkpoint, send ``sig``; returns the finished process."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.Popen(
        cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )
    last = lambda: (
        list((runs / "stages").glob("pf_source-*/stage_last.pt"))
        if (runs / "stages").exists()
        else []
    )
    before = {f: f.stat().st_mtime_ns for f in last()}
    deadline = time.time() + 300
    while time.time() < deadline and p.poll() is None:
        now = last()
        if now and any(f not in before or f.stat().st_mtime_ns != before[f] for f in now):
            break
        time.sleep(0.02)
    p.send_signal(sig)
    out, err = p.communicate(timeout=300)
    return subprocess.CompletedProcess(cmd, p.returncode, out, err)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    runs = tmp_path_factory.mktemp("plain")
    p = run(train_cmd(runs))
    assert p.returncode == 0, p.stderr[-2000:]
    return runs


def test_killed_twice_and_resumed_equals_uninterrupted(uninterrupted, tmp_path):
    cmd = train_cmd(tmp_path)
    p1 = interrupt(cmd, tmp_path, signal.SIGTERM)
    assert p1.returncode == 128 + signal.SIGTERM, p1.stderr[-2000:]
    assert "SIGTERM at" in p1.stderr and "run the same command again" in p1.stderr
    (ck,) = list((tmp_path / "stages").glob("pf_source-*/stage_last.pt"))
    frames1 = safe_load(ck)["counters"]["frames"]
    assert 0 < frames1 < 1200
    p2 = interrupt(cmd, tmp_path, signal.SIGINT)  # Ctrl-C in the resumed run
    assert p2.returncode == 128 + signal.SIGINT, p2.stderr[-2000:]
    assert f"resumed from {ck} at {frames1} frames" in p2.stderr
    frames2 = safe_load(ck)["counters"]["frames"]
    assert frames1 < frames2 < 1200
    p3 = run(cmd)
    assert p3.returncode == 0, p3.stderr[-2000:]
    assert f"at {frames2} frames" in p3.stderr
    assert not ck.exists()  # a finished stage keeps stage.pt, not the resume checkpoint
    a, b = stage_metrics(uninterrupted), stage_metrics(tmp_path)
    assert same(a, b), {k: (a[k], b.get(k)) for k in a if not same({k: a[k]}, {k: b.get(k)})}
    # TensorBoard: one run, whose episode returns are those of the uninterrupted run (what the
    # killed runs logged after their last checkpoint is purged on resume)
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    def returns(runs):
        (d,) = {e.parent for e in (runs / "tb").rglob("events.out.tfevents.*")}
        acc = EventAccumulator(str(d), size_guidance={"scalars": 0})
        acc.Reload()
        return [(e.step, e.value) for e in acc.Scalars("train/episode_reward")]

    assert returns(tmp_path) == returns(uninterrupted)


def test_resume_false_starts_over_deterministically_and_old_checkpoints_are_refused(
    uninterrupted, tmp_path
):
    cmd = train_cmd(tmp_path)
    p1 = interrupt(cmd, tmp_path, signal.SIGTERM)
    assert p1.returncode == 128 + signal.SIGTERM, p1.stderr[-2000:]
    (ck,) = list((tmp_path / "stages").glob("pf_source-*/stage_last.pt"))
    # a checkpoint without resume state (an older format): one clear line, exit 2
    old = safe_load(ck)
    del old["resume"]
    atomic_save(old, ck)
    p2 = run(cmd)
    assert p2.returncode == 2 and "has no resume state" in p2.stderr and "resume=false" in p2.stderr
    assert "Traceback" not in p2.stderr
    p3 = run([*cmd, "resume=false"])
    assert p3.returncode == 0, p3.stderr[-2000:]
    assert "resumed" not in p3.stderr
    # determinism: this run from scratch equals the uninterrupted one, metrics and actor
    assert same(stage_metrics(uninterrupted), stage_metrics(tmp_path))
    (a,) = list((uninterrupted / "stages").glob("pf_source-*/actor.pt"))
    (b,) = list((tmp_path / "stages").glob("pf_source-*/actor.pt"))
    sa, sb = safe_load(a)["actor"], safe_load(b)["actor"]
    assert sa.keys() == sb.keys() and all(torch.equal(sa[k], sb[k]) for k in sa)


def test_env_state_round_trip_continues_identically():
    from usv_marl.envs import UsvFleetEnv

    def make():
        return UsvFleetEnv(
            num_envs=3, task="formation", num_followers=2, seed=5, random_start_along=(-5.0, 5.0)
        )

    a = make()
    td = a.reset()
    g = torch.Generator().manual_seed(0)

    def act(td):
        td["leader", "action"] = torch.zeros(3, 1, 1)
        td["follower", "action"] = 2.0 * torch.rand(3, 2, 1, generator=g)
        return td

    for _ in range(30):
        _, td = a.step_and_maybe_reset(act(td))
    saved = a.task.state_dict()
    path = atomic_save(
        {"format": 1, "env": saved},
        Path(os.environ.get("TMPDIR", "/tmp")) / f"env_state_{os.getpid()}.pt",
    )
    loaded = torch.load(path, weights_only=True)["env"]  # tensors and dicts only
    path.unlink()
    b = make()
    b.reset()
    b.task.load_state_dict(loaded)
    outs = []
    for env in (a, b):
        g = torch.Generator().manual_seed(1)  # the same actions for both
        t = td.clone()
        for _ in range(700):  # past the 600-step truncation: resets draw from the restored RNG
            _, t = env.step_and_maybe_reset(act(t))
        outs.append(
            (
                env.task.core.state.x.clone(),
                env.task.core.state.psi.clone(),
                t["follower", "observation"].clone(),
            )
        )
    for x, y in zip(*outs):
        assert torch.equal(x, y)


def test_env_state_saved_before_out_table_loads():
    """An env state saved when the outputs had separate info and reward_parts (and no episode
    flags) loads: the same outputs and the same next step as the state saved now."""
    from usv_marl.envs.torchrl_env import UsvFleetEnv

    a = UsvFleetEnv(num_envs=3, task="formation", num_followers=2, seed=5)
    td = a.reset()
    td.update(a.full_action_spec.zero())
    for _ in range(5):
        _, td = a.step_and_maybe_reset(td)
    saved = a.task.state_dict()
    old = dict(saved["out"])
    old["info"], old["reward_parts"] = old["table"][..., :6].clone(), old["table"][..., 6:].clone()
    del old["table"], old["ended"]
    outs = []
    for state in (saved, {**saved, "out": old}):
        b = UsvFleetEnv(num_envs=3, task="formation", num_followers=2, seed=9)
        b.reset()
        b.task.load_state_dict(state)
        before = b.task.out
        t = td.clone()
        _, t = b.step_and_maybe_reset(t)
        outs.append((before.table, before.ended, t["follower", "observation"], t["leader", "info"]))
    for x, y in zip(*outs):
        if isinstance(x, torch.Tensor):
            assert torch.equal(x, y)
        else:
            for k in x.keys(True, True):
                assert torch.equal(x[k], y[k]), k


def test_corrupted_resume_checkpoint_is_one_clear_error(tmp_path):
    from usv_marl.stage_loop import restore_checkpoint

    ck = tmp_path / "stage_last.pt"
    atomic_save({"format": 1, "kind": "stage", "x": torch.zeros(1000)}, ck)
    ck.write_bytes(ck.read_bytes()[:300])
    with pytest.raises(CheckpointError, match="stage_last.pt is unreadable"):
        restore_checkpoint(ck, None, None, None, None, None)


def test_evaluation_is_deterministic(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    outs = []
    for d in ("a", "b"):
        p = subprocess.run(
            [
                sys.executable,
                "-m",
                "usv_marl.evaluate",
                "scenario=paper_pf",
                "guidance=ddpg",
                "scenario.duration=30",
                "figures=false",
                f"hydra.run.dir={tmp_path / d}",
            ],
            cwd=ROOT,
            capture_output=True,
            text=True,
            env=env,
        )
        assert p.returncode == 0, p.stderr[-2000:]
        outs.append((tmp_path / d / "metrics.json").read_text())
    assert outs[0] == outs[1]

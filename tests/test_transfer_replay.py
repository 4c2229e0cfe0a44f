"""algorithm.transfer_replay: a transferred path-following stage starts with its source's replay
buffer, every stored n-step reward relabelled with the new reward (docs/training.md)."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from tensordict import TensorDict

from tests.conftest import CONF_DIR, compose_tiny_pf_target
from usv_marl.agents.checkpoint import CheckpointError
from usv_marl.rewards import SOURCE_REWARD, TARGET_REWARD, PFRewardParams, pf_reward_from_basis
from usv_marl.stage_loop import REPLAY_FILE, REWARD_BASIS, NStep, setup_stage
from usv_marl.train import run_curriculum, stage_key


def test_n_step_sums_the_basis_as_it_sums_the_reward():
    """For a reward that is the weighted basis at every step, the n-step transitions' reward
    is the same weighting of their n-step basis, across episode ends (B = 3 streams)."""
    p = PFRewardParams(0.5, 1.5, 0.02)
    g = torch.Generator().manual_seed(0)
    nstep, got = NStep(3, 0.9), []
    for k in range(12):
        basis = torch.randn(3, 4, generator=g)
        done = torch.tensor([[k == 4], [k == 7], [False]])
        tr = TensorDict(
            {
                "observation": torch.randn(3, 2, generator=g),
                "action": torch.zeros(3, 1),
                "next": {
                    "observation": torch.randn(3, 2, generator=g),
                    "reward": pf_reward_from_basis(basis, p).unsqueeze(-1),
                    REWARD_BASIS: basis,
                    "done": done,
                    "terminated": done,
                },
            },
            batch_size=[3],
        )
        out = nstep.push(tr)
        if out is not None:
            got.append(out)
    got = torch.cat(got)
    assert got.shape[0] >= 25
    relabelled = pf_reward_from_basis(got["next", REWARD_BASIS], p).unsqueeze(-1)
    torch.testing.assert_close(relabelled, got["next", "reward"], rtol=1e-5, atol=1e-5)


def _cfg(tmp_path, *ov):
    return compose_tiny_pf_target(tmp_path, *ov, transfer_frames=200)


def test_the_target_stage_starts_with_the_source_buffer_relabelled(tmp_path):
    """pf_source writes its buffer (replay.pt); pf_target with transfer_replay starts with all of
    it, each reward the target reward of the stored basis (not the source reward it was stored
    with), and ends holding it and its own transitions. The key enters only the transferred
    stage's hash, and only when on."""
    on = _cfg(tmp_path, "algorithm.transfer_replay=true")
    off = _cfg(tmp_path)
    k = lambda c, i: stage_key(c, c.curriculum.stages[i], None if i == 0 else "parent")
    assert k(on, 0) == k(off, 0)
    assert k(_cfg(tmp_path, "algorithm.transfer_replay=false"), 1) == k(off, 1) != k(on, 1)
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        f_on, f_off = (
            compose("train", overrides=["+experiment=formation", *ov])
            for ov in (["algorithm.transfer_replay=true"], [])
        )
    # a formation stage keeps no buffer to carry: its key does not see the option
    kf = lambda c: stage_key(c, c.curriculum.stages[2], "parent")
    assert kf(f_on) == kf(f_off)
    previous = torch.get_num_threads()
    try:
        src, tgt = run_curriculum(on, tmp_path / "out")["stages"]
        stored = torch.load(Path(src["dir"]) / REPLAY_FILE, weights_only=True)
        n_src = stored["transitions"]["action"].shape[0]
        # every 4-env step of 400 frames less the windows that end in a truncation
        assert 300 <= n_src <= 400, n_src
        source_reward = stored["transitions"]["next"]["reward"]
        basis = stored["transitions"]["next"][REWARD_BASIS]
        torch.testing.assert_close(
            pf_reward_from_basis(basis, SOURCE_REWARD).unsqueeze(-1), source_reward
        )
        su = setup_stage(on, on.curriculum.stages[1], Path(src["checkpoint"]), None)
        assert su.carried == n_src == len(su.rb)
        carried = su.rb.storage.get(torch.arange(n_src))
        torch.testing.assert_close(carried["action"], stored["transitions"]["action"])
        target = pf_reward_from_basis(basis, TARGET_REWARD).unsqueeze(-1)
        torch.testing.assert_close(carried["next", "reward"], target)
        assert (carried["next", "reward"] - source_reward).abs().max() > 0.05
        # the stage trained on it: its own buffer file holds the carried and its own transitions
        ended = torch.load(Path(tgt["dir"]) / REPLAY_FILE, weights_only=True)
        assert n_src + 100 <= ended["transitions"]["action"].shape[0] <= n_src + 200
        # without the option the transferred stage starts empty
        assert (
            len(setup_stage(off, off.curriculum.stages[1], Path(src["checkpoint"]), None).rb) == 0
        )
        # a source stage without its buffer (trained before stages kept one): one clear error
        (Path(src["dir"]) / REPLAY_FILE).unlink()
        with pytest.raises(
            CheckpointError, match="algorithm.transfer_replay: .*replay.pt is missing"
        ):
            setup_stage(on, on.curriculum.stages[1], Path(src["checkpoint"]), None)
    finally:
        torch.set_num_threads(previous)
    assert tgt["metrics"]["frames"] == 200

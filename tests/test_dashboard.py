"""TensorBoard as a user reads it: a short curriculum (pf_source -> pf_target -> formation),
read back with TensorBoard's own EventAccumulator; run names, the live evaluation's points,
figures, throughput, hparams and final metrics; the fleet GIF; and that how often the live
evaluation runs never changes what a stage learns."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from tests.conftest import CONF_DIR
from usv_marl.config import register_configs
from usv_marl.dashboard import run_name

register_configs()

# a tiny curriculum: every stage evaluates 5 times on short scenarios (sim.dt = 0.1 s halves the steps)
TINY = [
    "budget.pf_frames=1600",
    "budget.pf_transfer_frames=800",
    "budget.formation_frames=1600",
    "budget.num_envs=4",
    "budget.init_random_frames=200",
    "budget.updates_per_step=1",
    "budget.formation_updates_per_step=1",
    "algorithm.hidden=[16,16]",
    "live_eval.points=5",
    "live_eval.episodes=3",
    "scenario.duration=26",
    "eval_formation.duration=16",
    "eval_formation.leader_burst=null",
    "sim.dt=0.1",
    "env.max_steps=100",
    "progress=false",
]
RUN = re.compile(r"^[^/]+/(ddpg|td3)/seed\d+(/[^/]+)?/[^/]+$")


def _cfg(*overrides):
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        return compose("train", overrides=list(overrides))


def _runs(root: Path) -> dict:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out = {}
    for d in sorted({e.parent for e in root.rglob("events.out.tfevents.*")}):
        acc = EventAccumulator(str(d), size_guidance={"scalars": 0, "images": 0, "tensors": 0})
        acc.Reload()
        out[d.relative_to(root).as_posix()] = acc
    return out


def _hparams(acc) -> dict:
    from tensorboard.plugins.hparams import plugin_data_pb2

    hp, kinds = {}, set()
    for content in acc.PluginTagToContent("hparams").values():
        d = plugin_data_pb2.HParamsPluginData.FromString(content)
        kinds.add(d.WhichOneof("data"))
        if d.HasField("session_start_info"):
            for k, v in d.session_start_info.hparams.items():
                hp[k] = v.string_value or v.number_value or v.bool_value
    # a session's start and end, and no experiment summary of its own (TensorBoard builds the
    # table from every run's hparams and scalars)
    assert kinds == {"session_start_info", "session_end_info"}, kinds
    return hp


@pytest.fixture(scope="module")
def curriculum(tmp_path_factory):
    from usv_marl.train import run_curriculum

    d = tmp_path_factory.mktemp("dash")
    cfg = _cfg("+experiment=formation", *TINY, f"runs_dir={d}/runs")
    previous = torch.get_num_threads()
    try:
        summary = run_curriculum(cfg, d / "out")
    finally:
        torch.set_num_threads(previous)
    return cfg, d, summary


def test_one_readable_run_per_stage_with_live_eval_figures_and_hparams(curriculum):
    cfg, _d, summary = curriculum
    runs = _runs(Path(cfg.tensorboard_dir))
    # one run per stage (no second hparams run), named <experiment>/<algorithm>/seed<N>/<stage>
    assert sorted(runs) == [
        f"formation/ddpg/seed0/{s}" for s in ("formation", "pf_source", "pf_target")
    ]
    assert all(RUN.match(r) for r in runs)
    for stage in summary["stages"]:
        acc = runs[f"formation/ddpg/seed0/{stage['name']}"]
        scalars, images = acc.Tags()["scalars"], acc.Tags()["images"]
        pf = stage["name"] != "formation"
        live = (
            (
                "eval/cross_track_rmse_after_25s",
                "eval/command_total_variation",
                "eval/episodes_converged_fraction",
            )
            if pf
            else ("eval/alpha_error_mean_after_15s_deg",)
        )
        for tag in live:
            steps = [e.step for e in acc.Scalars(tag)]
            assert len(steps) >= 5 and steps[-1] == stage["metrics"]["frames"], (
                stage["name"],
                tag,
                steps,
            )
        figure = "eval/trajectory" if pf else "eval/formation"
        assert figure in images and len(acc.Images(figure)) >= 5
        for tag in (
            "train/episode_reward",
            "loss/critic",
            "throughput/frames_per_s",
            "throughput/updates_per_s",
            "throughput/share_env",
            "throughput/share_update",
            "throughput/share_eval",
        ):
            assert tag in scalars, (stage["name"], tag)
        shares = [acc.Scalars(f"throughput/share_{k}")[-1].value for k in ("env", "update", "eval")]
        assert all(0 <= s <= 1 for s in shares) and sum(shares) <= 1.0 + 1e-6
        # hparams: the lead keys, seed and stage, and the final metrics as metrics and scalars
        h = _hparams(acc)
        assert h["1_experiment"] == "formation" and h["2_algorithm"] == "ddpg"
        assert h["4_stage"] == stage["name"] and "3_seed" in h
        assert Path(h["stage_dir"]).name == Path(stage["dir"]).name  # the config hash lives there
        assert h["5_stage_key"] == Path(stage["dir"]).name.rsplit("-", 1)[1]
        key = "final/cross_track_rmse_after_25s" if pf else "final/alpha_error_mean_after_15s_deg"
        want = stage["metrics"][key.split("/", 1)[1]]
        assert key in scalars and acc.Scalars(key)[-1].value == pytest.approx(want, rel=1e-6)
        assert "final/wall_s" in scalars and "final/time_share_eval" in scalars
        # the GIF of the final evaluation, linked from the hparams
        gif = Path(stage["dir"]) / "fleet.gif"
        assert gif.is_file() and h["gif"] == str(gif)
        assert 0 <= stage["metrics"]["time_share"]["eval"] <= 1


def test_cached_stages_show_under_the_experiment_that_reuses_them(curriculum, tmp_path):
    from usv_marl.train import run_curriculum

    _, d, _ = curriculum
    again = _cfg("+experiment=pf_target", *TINY, f"runs_dir={d}/runs")
    summary = run_curriculum(again, tmp_path / "out")
    assert all(st["skipped"] for st in summary["stages"])
    runs = _runs(Path(again.tensorboard_dir))
    assert {"pf_target/ddpg/seed0/pf_source", "pf_target/ddpg/seed0/pf_target"} <= set(runs)
    src, dst = runs["formation/ddpg/seed0/pf_source"], runs["pf_target/ddpg/seed0/pf_source"]
    tag = "eval/cross_track_rmse_after_25s"
    assert [e.value for e in dst.Scalars(tag)] == [e.value for e in src.Scalars(tag)]
    # a stage of another key trained under that name later is not overwritten by the cached copy
    from usv_marl.dashboard import copy_run

    root = Path(again.tensorboard_dir)
    assert not copy_run(
        root / "formation/ddpg/seed0/pf_source",
        root / "pf_target/ddpg/seed0/pf_source",
        "other-key",
    )


def test_live_eval_cadence_does_not_change_what_is_learned(curriculum, tmp_path):
    """The same pf_source stage with 1 evaluation instead of 5 ends with the same weights."""
    from usv_marl.train import run_curriculum

    _, _, summary = curriculum
    one = _cfg(
        "+experiment=formation",
        *TINY,
        "live_eval.points=1",
        "live_eval.gif=false",
        f"runs_dir={tmp_path}/runs",
        "curriculum.stages=[{name: pf_source, task: path_following, reward: {lambda_x: 1.0, lambda_y: 1.0, c: 0.0}}]",
    )
    st = run_curriculum(one, tmp_path / "out")["stages"][0]
    ref = next(s for s in summary["stages"] if s["name"] == "pf_source")
    # points and gif are not part of the stage's key
    assert Path(st["dir"]).name == Path(ref["dir"]).name
    a, b = (torch.load(Path(x["actor"]), weights_only=True)["actor"] for x in (st, ref))
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert (
        st["metrics"]["cross_track_rmse_after_25s"] == ref["metrics"]["cross_track_rmse_after_25s"]
    )


def test_run_names_carry_a_sweeps_overrides():
    assert (
        run_name("formation", "ddpg", 0, "pf_source", ["+experiment=formation"])
        == "formation/ddpg/seed0/pf_source"
    )
    # a multirun job: the swept keys name it; seed, algorithm and plumbing never repeat
    n = run_name(
        "pf_target",
        "td3",
        2,
        "pf_target",
        [
            "+experiment=pf_target",
            "seed=2",
            "algorithm=td3",
            "budget.tau=0.01",
            "algorithm.batch_size=256",
            "threads=1",
            "runs_dir=/a/b",
            "hydra.launcher.n_jobs=2",
        ],
    )
    assert (
        n == "pf_target/td3/seed2/algorithm.batch_size=256,budget.tau=0.01/pf_target"
        and RUN.match(n)
    )
    assert (
        "/"
        not in run_name(
            "e", "ddpg", 0, "s", ["curriculum.pf_checkpoint=x", "env.path_length=1/2"]
        ).split("/")[3]
    )
    many = [f"algorithm.key_{i}={i}" for i in range(40)]
    long, other = run_name("e", "ddpg", 0, "s", many), run_name("e", "ddpg", 0, "s", many[:-1])
    # capped for the file system, and still unique
    assert len(long.split("/")[3]) <= 120 and long != other


def test_fleet_gif_frames_follow_the_fleet():
    """The camera window is centred on the fleet wherever it is along the route."""
    from usv_marl.envs.render import FleetRenderer, frames_of_series

    T = 200
    t = np.arange(T) * 0.5
    s = {
        "t": t,
        "x": np.stack([t, t, t], 1),
        "y": np.stack([0 * t, 10 + 0 * t, -10 + 0 * t], 1),
        "psi": np.zeros((T, 3)),
    }
    paths = np.array([[[0, 0], [100, 0]], [[0, 10], [100, 10]], [[0, -10], [100, -10]]], float)
    frames = frames_of_series(
        s, paths, ["leader", "follower_0", "follower_1"], every=50, alpha_d=np.radians([0, 90, -90])
    )
    assert (
        len(frames) == 4 and frames[0].shape[-1] == 3 and not np.array_equal(frames[0], frames[-1])
    )
    r = FleetRenderer()
    from usv_marl.envs.render import FleetFrame

    r.draw_frame(
        FleetFrame(
            90.0,
            np.stack([s["x"][-1], s["y"][-1], s["psi"][-1]], -1),
            paths,
            ["a", "b", "c"],
            np.ones(3, bool),
        )
    )
    lo, hi = r.ax.get_ylim()
    # north window of 50 m around the fleet
    assert lo < s["x"][-1, 0] < hi and hi - lo == pytest.approx(50.0)
    labels = [a.get_window_extent() for a in r.a_label]
    assert not any(labels[i].overlaps(labels[j]) for i in range(3) for j in range(i + 1, 3))


def test_metrics_json_has_the_time_shares(curriculum):
    _, _, summary = curriculum
    for st in summary["stages"]:
        m = json.loads((Path(st["dir"]) / "metrics.json").read_text())
        assert set(m["time_share"]) == {"env", "update", "eval"}

"""``python -m usv_marl.train +experiment=pf_target``: run a curriculum of DDPG stages.

A curriculum (``curriculum.stages`` in the experiment config) is an ordered list of
stages; each names its task, its reward and what it is initialised from (an earlier
stage, whose every network parameter is transferred, or a checkpoint file). A stage
whose checkpoint for the same stage config (and everything it depends on) already exists
is skipped (``cache=false`` retrains). Stage folders live under
``runs_dir/stages/<name>-<hash>/`` (checkpoints, metrics.json, fleet.gif), and its TensorBoard
run under ``tensorboard_dir`` (``usv_marl/dashboard.py``);
the Hydra run folder gets ``train_summary.json``.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import signal
import sys
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from usv_marl.agents.checkpoint import atomic_save, safe_load
from usv_marl.cli import guarded
from usv_marl.config import register_configs, validate_train
from usv_marl.dashboard import LEAD, flatten, run_name
from usv_marl.episodes import with_stage
from usv_marl.provenance import git_commit
from usv_marl.stage_loop import Interrupted

register_configs()

TB_RUN_FILE = "tensorboard_run.txt"  # in a stage folder: the TensorBoard run that trained it


# Keys that change how fast a stage runs or what it checks, never its result
_NEVER = {
    # algorithm.tau is budget.tau in training (validate_train), which the key has
    "algorithm": ("compile", "tau"),
    "sim": ("compile", "check_finite"),
    "live_eval": ("points", "gif"),
}
# Config keys that cannot change a stage of the given task (so changing them keeps its cache)
_NOT_FOR = {
    "path_following": {
        "budget": ("formation_frames", "formation_updates_per_step"),
        "env": (
            "formation_followers",
            "random_start_along",
            "formation_speed",
            "heading_hold_speed",
            "formation_potential",
            "formation_potential_damping",
        ),
    },
    "formation": {
        "budget": ("pf_frames", "pf_transfer_frames"),
        "env": (
            "random_speed",
            "random_y_e",
            "random_psi_deg",
            "random_path_angle_deg",
            "random_path_length",
            "random_start_delay",
            "pf_integral",
        ),  # the frozen PFACN's inputs follow its checkpoint (and its key, the parent's)
        "algorithm": (
            "pf_int_scale",
            "critic_previous_action",
            "transfer_replay",
            "pf_features",
            "pf_mirror_odd",
        ),
        # followers leaving only changes whom the periodic evaluation judges
        "eval_formation": ("leaves",),
        "live_eval": ("episodes", "seed"),
    },
}


# Switches added after stages were cached: while a switch is off (as every earlier stage was
# trained), neither it nor the keys that only matter with it enter the hash
_ONLY_WHEN_ON = {
    ("algorithm", "fused_adam"): {"algorithm": ("fused_adam",)},
    ("algorithm", "critic_previous_action"): {"algorithm": ("critic_previous_action",)},
    ("algorithm", "prior"): {
        "algorithm": ("prior", "prior_frames", "prior_fit_updates", "prior_critic_updates")
    },
    ("env", "pf_integral"): {"env": ("pf_integral",), "algorithm": ("pf_int_scale",)},
    ("env", "random_route"): {"env": ("random_route", "acceptance_radius")},
    ("env", "random_start_delay"): {"env": ("random_start_delay",)},
    ("env", "random_disturbance_scale"): {"env": ("random_disturbance_scale",)},
    ("env", "heading_hold_speed"): {"env": ("heading_hold_speed",)},
    ("env", "formation_potential"): {"env": ("formation_potential", "formation_potential_damping")},
    # a stage trained with the letter's eq. (5) before the damped one existed keeps its key
    ("env", "formation_potential_damping"): {"env": ("formation_potential_damping",)},
    ("eval_formation", "heading_hold_speed"): {"eval_formation": ("heading_hold_speed",)},
    ("algorithm", "transfer_critic_updates"): {"algorithm": ("transfer_critic_updates",)},
    ("algorithm", "transfer_actor_anchor"): {"algorithm": ("transfer_actor_anchor",)},
    ("algorithm", "actor_average_rate"): {"algorithm": ("actor_average_rate",)},
    ("algorithm", "actor_lr_decay"): {"algorithm": ("actor_lr_decay",)},
    ("algorithm", "actor_rate_penalty"): {"algorithm": ("actor_rate_penalty",)},
    ("algorithm", "actor_rate_l1"): {"algorithm": ("actor_rate_l1",)},
    ("algorithm", "actor_spatial_penalty"): {
        "algorithm": ("actor_spatial_penalty", "actor_spatial_sigma")
    },
    ("algorithm", "transfer_replay"): {"algorithm": ("transfer_replay",)},
    ("algorithm", "prior_pull"): {"algorithm": ("prior_pull", "prior_pull_width")},
    ("algorithm", "pf_features"): {"algorithm": ("pf_features",)},
    ("algorithm", "pf_mirror_odd"): {"algorithm": ("pf_mirror_odd",)},
    ("algorithm", "prior_k_chi"): {"algorithm": ("prior_k_chi",)},
    ("algorithm", "prior_course_lead"): {"algorithm": ("prior_course_lead",)},
    ("algorithm", "prior_pull_course_lead"): {"algorithm": ("prior_pull_course_lead",)},
    ("algorithm", "actor_hidden"): {"algorithm": ("actor_hidden",)},
}

# switches of _ONLY_WHEN_ON that are on whenever they are set, even to 0 (a pull lead of 0 is
# not the jump-start law's lead)
_SET_MEANS_ON = ("prior_pull_course_lead",)

# budget keys that only matter to a stage with select: best
_VALIDATION = (
    "validation_every_frames",
    "validation_episodes",
    "validation_seed",
    "validation_min_converged",
    "validation_max_median_rmse",
)


def stage_key(cfg, stage, parent_key: str | None) -> str:
    """A hash of everything that determines a stage's result (and nothing else)."""
    drop = dict(_NOT_FOR.get(stage.task, {}))
    st = OmegaConf.to_container(stage, resolve=True)
    # the stage's own env changes enter as the env it trains on
    st.pop("env", None)
    st.pop("algorithm", None)  # ... and its own algorithm changes as the algorithm it trains with
    # added after stages were cached: the letter's width (1 m) keeps every earlier key
    if float(st["reward"].get("sigma_y", 1.0)) == 1.0:
        st["reward"].pop("sigma_y", None)
    cfg = with_stage(cfg, stage)
    # no validation runs: neither its keys nor select can change the stage
    if st.get("select", "last") == "last":
        st.pop("select", None)
        drop["budget"] = drop.get("budget", ()) + _VALIDATION
    for (group, switch), keys in _ONLY_WHEN_ON.items():
        value = cfg[group].get(switch, False)
        if (value is None) if switch in _SET_MEANS_ON else not value:
            for k, v in keys.items():
                drop[k] = drop.get(k, ()) + v
    if stage.init_from is None:  # only a transferred stage waits for its critic
        drop["algorithm"] = drop.get("algorithm", ()) + (
            "transfer_critic_updates",
            "transfer_actor_anchor",
            "transfer_replay",
        )
    groups = [
        "algorithm",
        "budget",
        "env",
        "vessel",
        "controller",
        "scenario" if stage.task == "path_following" else "eval_formation",
        "sim",
        "live_eval",
    ]
    parts = {
        "stage": st,
        "parent": parent_key,
        **{
            k: {
                kk: v
                for kk, v in OmegaConf.to_container(cfg[k], resolve=True).items()
                if kk not in drop.get(k, ()) + _NEVER.get(k, ())
            }
            for k in groups
        },
        "seed": cfg.seed,
    }
    # transferred stages learn after a warm-up with the given policy
    if stage.init_from is not None:
        parts["transfer_warmup"] = True
    return hashlib.sha1(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:10]


def run_curriculum(cfg: DictConfig, out_dir: Path) -> dict:
    from usv_marl.dashboard import StageBoard, copy_run
    from usv_marl.stage_loop import StageResult, train_stage

    validate_train(cfg)
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    results: dict[str, StageResult] = {}
    keys: dict[str, str] = {}
    pf_actor, pf_key = None, None
    if cfg.curriculum.pf_checkpoint:
        pf_actor = Path(cfg.curriculum.pf_checkpoint)
        safe_load(pf_actor, "python -m usv_marl.train +experiment=pf_target")
        pf_key = hashlib.sha1(pf_actor.read_bytes()).hexdigest()[:10]
    for stage in cfg.curriculum.stages:
        init, parent = None, None
        if stage.task == "formation":
            parent = pf_key
        if stage.init_from is not None:
            if stage.init_from in results:
                init, parent = results[stage.init_from].checkpoint, keys[stage.init_from]
            else:
                init = Path(stage.init_from)
                parent = hashlib.sha1(init.read_bytes() if init.is_file() else b"").hexdigest()[:10]
                safe_load(init, "python -m usv_marl.train +experiment=pf_source")
        key = stage_key(cfg, stage, parent)
        keys[stage.name] = key
        d = Path(cfg.runs_dir) / "stages" / f"{stage.name}-{key}"
        done = d / "stage.pt"
        d.mkdir(parents=True, exist_ok=True)
        name = run_name(cfg.experiment, cfg.algorithm.name, cfg.seed, stage.name, _overrides())
        # two jobs of one sweep with the same stage config: one trains, one waits
        with _stage_lock(d):
            if cfg.cache and done.is_file():
                ck = safe_load(done)
                res = StageResult(
                    stage.name,
                    d,
                    done,
                    d / "actor.pt",
                    json.loads(ck.get("metrics", "{}")),
                    skipped=True,
                )
                print(
                    f"[{stage.name}] found {done}: skipped (cache=false retrains)", file=sys.stderr
                )
                # the stage's run shows under this experiment's name too
                trained_in = d / TB_RUN_FILE
                if trained_in.is_file():
                    copy_run(
                        Path(trained_in.read_text().strip()), Path(cfg.tensorboard_dir) / name, key
                    )
            else:
                board = StageBoard(cfg.tensorboard_dir, name, key, stage_hparams(cfg, stage, key))
                (d / TB_RUN_FILE).write_text(str(board.dir))
                try:
                    res = train_stage(cfg, stage, d, init, board, pf_checkpoint=pf_actor)
                finally:  # an interrupted or failed stage keeps what it logged
                    board.close()
        results[stage.name] = res
        if stage.task == "path_following" and not cfg.curriculum.pf_checkpoint:
            pf_actor, pf_key = res.actor_checkpoint, key
    last = list(results.values())[-1]
    summary = {
        "experiment": cfg.experiment,
        "stages": [
            {
                "name": r.name,
                "dir": str(r.directory),
                "checkpoint": str(r.checkpoint),
                "actor": str(r.actor_checkpoint),
                "skipped": r.skipped,
                "metrics": r.metrics,
            }
            for r in results.values()
        ],
    }
    if cfg.export:
        card = {
            "command": " ".join(["python -m usv_marl.train", *_overrides()]),
            "experiment": cfg.experiment,
            "seed": cfg.seed,
            "stage": last.name,
            "git_commit": git_commit(),
            "torch": torch.__version__,
            "metrics_paper_pf": last.metrics,
            "stages": summary["stages"],
            "config": OmegaConf.to_container(cfg, resolve=True),
        }
        actor = safe_load(last.actor_checkpoint)
        actor["card"] = json.dumps(card, default=str)
        atomic_save(actor, cfg.export)
        Path(cfg.export).with_suffix(".json").write_text(json.dumps(card, indent=2, default=str))
        summary["exported"] = str(cfg.export)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "train_summary.json").write_text(json.dumps(summary, indent=2))
    return summary


@contextlib.contextmanager
def _stage_lock(d: Path):
    """An exclusive lock on a stage folder (POSIX flock; a no-op where there is none)."""
    try:
        import fcntl
    except ImportError:  # pragma: no cover (Windows)
        yield
        return
    with open(d / ".lock", "w") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def stage_hparams(cfg, stage, key: str) -> dict:
    """A stage's hparams for TensorBoard: experiment, algorithm, seed and stage first (the
    HPARAMS table sorts by name, hence the numbers), then its config hash, the command-line
    overrides, and the algorithm's, budget's and reward's values."""
    hp = dict(zip(LEAD, (cfg.experiment, cfg.algorithm.name, int(cfg.seed), stage.name)))
    hp["5_stage_key"] = key
    hp["overrides"] = " ".join(_overrides())
    for group in ("algorithm", "budget"):
        hp.update(flatten(OmegaConf.to_container(cfg[group], resolve=True), group + "."))
    hp.update(flatten(OmegaConf.to_container(stage.reward, resolve=True), "reward."))
    return {k: v for k, v in hp.items() if isinstance(v, (int, float, str, bool))}


def _overrides() -> list[str]:
    try:
        return list(HydraConfig.get().overrides.task)
    except ValueError:  # not under Hydra
        return []


@hydra.main(config_path="../conf", config_name="train", version_base="1.3")
def main(cfg: DictConfig) -> float:
    out = Path(HydraConfig.get().runtime.output_dir)
    try:
        summary = guarded("usv_marl.train", lambda: run_curriculum(cfg, out), out)
    except Interrupted as e:
        print(f"usv_marl.train: {e}", file=sys.stderr)
        h = e.previous_handler
        if callable(h) and h is not signal.default_int_handler:
            h(e.signum, None)  # e.g. submitit's handler, which requeues the job on SLURM
        sys.exit(128 + e.signum)
    except KeyboardInterrupt:  # a second Ctrl-C: stop at once
        print(
            "usv_marl.train: stopped by a second Ctrl-C; the last periodic checkpoint is kept",
            file=sys.stderr,
        )
        sys.exit(130)
    if summary is None:  # a failed job of a multirun (failed.json says why)
        return float("nan")
    print(out / "train_summary.json")
    m = summary["stages"][-1]["metrics"]
    value = m.get("cross_track_rmse_after_25s")
    return float("nan") if value is None else float(value)


if __name__ == "__main__":
    main()

"""``make pretrained``: the shipped PFACN, one seed (0, fixed before training) of the guided PF
recipe, or any PF curriculum's seeds as an ensemble or a selection.

    python experiments/pretrained.py [--experiment guided_pf] [--seeds 0] [--jobs 1]
                                     [--out usv_marl/pretrained/pfacn.pt] [--reuse]
                                     [--select single|ensemble|validation|converged] [--reduce mean|median]

1. **Train** ``+experiment=guided_pf`` (pf_source -> pf_target of the guided recipe, default
   budget, docs/training.md; or another PF curriculum of conf/experiment, e.g. ``--experiment
   pf_target``, the letter's) for every seed: one Hydra
   multirun of ``usv_marl.train`` (``--jobs`` parallel jobs of one thread each on the joblib
   launcher), from scratch (``cache=false``) unless ``--reuse`` (the card then lists the
   stages taken from the cache).
2. **Ship** what ``--select`` says, with its card: this command, the commit, each seed's own
   training command, stage folder and metrics, and the shipped file's metrics on ``paper_pf``.
   ``--out`` gets the ``.pt`` and a ``.json`` card.
   - ``single`` (the default, one seed): that seed's target policy as a plain actor file; the
     seed is the one given, fixed before training, never chosen on results.
   - ``ensemble`` (two or more seeds): one ensemble checkpoint whose r_d is the
     mean of the members' (``EnsembleActor``; docs/training.md says why; ``--reduce median``:
     their per-step median, docs/training.md).
   - ``validation`` (two or more seeds): the member with the lowest cross-track RMS after
     25 s on the budget's held-out validation episodes, as a plain actor file.
   - ``converged`` (two or more seeds): the member under which most of those episodes converge
     (|y_e| < 0.5 m held from 40 s, run for 60 s as a ``select: best_converged`` stage runs
     them), then the lower median RMSE after 25 s, as a plain actor file. With ``--jobs 2`` on
     two cores the learners train side by side, one thread each.

Every seed's card entry holds its score on the budget's held-out validation episodes
(``validate_actor``: drawn from the training distribution with their own seed, never an
evaluation scenario).
"""

from __future__ import annotations

import argparse
import datetime
import json
import sys
import tempfile
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir

from usv_marl.agents.actor_guidance import PF_OBS_DIMS, pf_ensemble_payload
from usv_marl.agents.checkpoint import atomic_save, load_actor, safe_load
from usv_marl.config import ENSEMBLE_RULES
from usv_marl.evaluate import run
from usv_marl.live_eval import validate_actor
from usv_marl.provenance import REPO_ROOT as ROOT
from usv_marl.provenance import git_commit
from usv_marl.studies import train_seeds

EXPERIMENT = "guided_pf"
SELECT = ("single", "ensemble", "validation", "converged")
# training overrides that also change the evaluation of the shipped file on paper_pf (a PF stage's
# evaluation scenario is cfg.scenario)
EVAL_GROUPS = ("vessel", "controller", "sim", "scenario")


def _shown(p: Path) -> str:
    """A path as the card shows it: relative to the repository when inside it."""
    p = p.resolve()
    return str(p.relative_to(ROOT)) if p.is_relative_to(ROOT) else str(p)


def eval_overrides(overrides: list[str]) -> list[str]:
    return [o for o in overrides if o.split("=")[0].split(".")[0].lstrip("+~") in EVAL_GROUPS]


def paper_pf_metrics(checkpoint: Path, overrides: list[str]) -> dict:
    ov = eval_overrides(overrides)
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose(
            "evaluate",
            overrides=[
                "scenario=paper_pf",
                "guidance=ddpg",
                f"guidance.checkpoint={checkpoint}",
                "figures=false",
                *ov,
            ],
        )
        m = run(cfg, Path(tempfile.mkdtemp(prefix="pretrained-eval-")))
    return {k: v for k, v in m.items() if isinstance(v, (int, float, str)) or v is None}


def validation_scores(
    actors: list[Path], experiment: str, overrides: list[str], converged: bool = False
) -> list[dict]:
    """Each target policy on the budget's held-out validation episodes of its training config:
    their return and cross-track RMS (``select: best``'s validation), or with ``converged`` how
    many converge and their median RMSE after 25 s (``select: best_converged``'s)."""
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose("train", overrides=[f"+experiment={experiment}", *overrides])
    stage = cfg.curriculum.stages[-1].copy()
    if converged:
        stage.select = "best_converged"
    return [validate_actor(cfg, stage, load_actor(p, stage.task, PF_OBS_DIMS)[0]) for p in actors]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--experiment",
        default=EXPERIMENT,
        help="the PF curriculum (conf/experiment; its last stage is the shipped policy)",
    )
    ap.add_argument(
        "--seeds",
        type=int,
        nargs="+",
        default=[0],
        help="training seeds (default 0, what ships; ensemble, validation and converged need two or more)",
    )
    ap.add_argument("--jobs", type=int, default=1, help="training jobs at once (one thread each)")
    ap.add_argument("--out", type=Path, default=ROOT / "usv_marl/pretrained/pfacn.pt")
    ap.add_argument(
        "--runs",
        type=Path,
        default=ROOT / "runs",
        help="runs_dir of the training jobs (stage folders, TensorBoard)",
    )
    ap.add_argument(
        "--reuse", action="store_true", help="reuse stages already trained for the same config"
    )
    ap.add_argument(
        "--sweep",
        type=Path,
        default=None,
        help="Hydra sweep folder (default outputs/pretrained/<UTC time>)",
    )
    ap.add_argument(
        "--select",
        choices=SELECT,
        default="single",
        help="ship the one seed's policy (default), the seed ensemble, the seed with the lowest "
        "validation cross-track RMS, or the seed under which most validation episodes converge",
    )
    ap.add_argument(
        "--reduce",
        choices=ENSEMBLE_RULES,
        default="mean",
        help="how the ensemble's members' r_d combine (with --select ensemble)",
    )
    ap.add_argument(
        "overrides", nargs="*", help="extra usv_marl.train overrides, e.g. budget=paper device=cuda"
    )
    a = ap.parse_args(argv)
    if a.select == "single" and len(a.seeds) != 1:
        ap.error(f"--seeds: --select single ships one seed, got {a.seeds}")
    if a.select != "single" and len(a.seeds) < 2:
        ap.error(f"--seeds: --select {a.select} needs two or more seeds, got {a.seeds}")
    if a.select != "ensemble" and a.reduce != "mean":
        ap.error(f"--reduce: combines an ensemble's members; --select {a.select} ships one policy")
    out, runs = a.out.resolve(), a.runs.resolve()
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%d-%H%M%S")
    extra = [*a.overrides, "threads=1", *([] if a.reuse else ["cache=false"])]
    sweep = a.sweep.resolve() if a.sweep else ROOT / "outputs" / "pretrained" / stamp
    summaries = train_seeds(a.seeds, a.jobs, runs, sweep, extra, experiment=a.experiment)
    members = []
    for s in a.seeds:
        last = summaries[s]["stages"][-1]
        members.append(
            {
                "seed": s,
                "actor": _shown(ROOT / last["actor"]),
                "stages": [
                    {**st, **{k: _shown(ROOT / st[k]) for k in ("dir", "checkpoint", "actor")}}
                    for st in summaries[s]["stages"]
                ],
                "metrics_paper_pf": last["metrics"],
                "command": " ".join(
                    [
                        "python -m usv_marl.train",
                        f"+experiment={a.experiment}",
                        f"seed={s}",
                        "threads=1",
                        *a.overrides,
                    ]
                ),
            }
        )
    actors = [ROOT / m["actor"] for m in members]
    for m, v in zip(members, validation_scores(actors, a.experiment, a.overrides)):
        m["validation"] = v
    if a.select == "converged":
        scores = validation_scores(actors, a.experiment, a.overrides, converged=True)
        for m, v in zip(members, scores):
            m["validation_converged"] = v
    reused = sorted(
        {f"{st['name']} (seed {m['seed']})" for m in members for st in m["stages"] if st["skipped"]}
    )
    if a.select == "ensemble":
        ck = pf_ensemble_payload(actors, reduce=a.reduce)
        kind = f"seed ensemble: r_d is the {a.reduce} of the members' r_d"
        what = f"{len(members)} members (seeds {a.seeds})"
    else:
        if a.select == "single":
            best = members[0]
            kind = f"one seed's target policy (seed {best['seed']}, fixed before training)"
            what = f"seed {best['seed']}"
        elif a.select == "validation":
            best = min(members, key=lambda m: m["validation"]["cross_track_rms_after_25s"])
            kind = f"the member with the lowest validation cross-track RMS after 25 s (seed {best['seed']})"
            what = f"seed {best['seed']} of {a.seeds}"
        else:  # the first of the highest scores: more converged, then the lower median
            best = max(members, key=lambda m: tuple(m["validation_converged"]["score"]))
            kind = (
                "the member under which most validation episodes converge, then the lower "
                f"median RMSE after 25 s (seed {best['seed']})"
            )
            what = f"seed {best['seed']} of {a.seeds}"
        ck = {k: v for k, v in safe_load(ROOT / best["actor"]).items() if k != "card"}
    card = {
        "command": " ".join(
            ["python experiments/pretrained.py", *(argv if argv is not None else sys.argv[1:])]
        ),
        "kind": kind,
        "select": a.select,
        **({"reduce": a.reduce} if a.select == "ensemble" else {}),
        "experiment": a.experiment,
        "seeds": a.seeds,
        "git_commit": git_commit(),
        "torch": torch.__version__,
        "written_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        # the multirun's wall-clock; stages reused from the cache took none of it
        "train_wall_s": summaries[a.seeds[0]]["sweep_wall_s"],
        "stages_reused_from_cache": reused,
        "members": members,
    }
    if a.select != "ensemble":
        card["selected_seed"] = best["seed"]
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(
        dir=out.parent
    ) as d:  # evaluate before replacing the shipped file
        card["metrics_paper_pf"] = paper_pf_metrics(
            atomic_save(ck, Path(d) / "candidate.pt"), a.overrides
        )
    card["metrics_paper_pf_overrides"] = eval_overrides(a.overrides)
    ck["card"] = json.dumps(card, default=str)
    atomic_save(ck, out)
    out.with_suffix(".json").write_text(json.dumps(card, indent=2, default=str))
    m = card["metrics_paper_pf"]
    print(
        f"{out}: {what}; paper_pf cross_track_rmse_after_25s "
        f"{m['cross_track_rmse_after_25s']:.3f} m, command_total_variation {m['command_total_variation']:.2f}"
    )


if __name__ == "__main__":
    main()

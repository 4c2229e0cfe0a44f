"""Checkpoints: atomic writes, ``weights_only=True`` loads, and clear errors.

Three kinds:

* a *stage checkpoint* (``stage.pt``): everything needed to continue or transfer a
  training stage: actor, critic, their targets, optimisers, exploration state, counters
  and the resolved config (as YAML text);
* an *actor checkpoint* (``pfacn.pt``, ``facn.pt``): the deterministic policy and what is
  needed to rebuild it (observation size, action bounds, hidden sizes, input scale, task);
* an *ensemble checkpoint* (``experiments/pretrained.py --select ensemble``): several actor checkpoints of one
  task, input size and action bound, whose actions are averaged, or whose median is taken
  (its ``reduce``: ``mean`` where absent; ``EnsembleActor``).

All three hold only tensors, numbers, strings, lists and dicts, so they load with
``torch.load(weights_only=True)``: a checkpoint never executes code.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import torch

FORMAT = 1


class CheckpointError(RuntimeError):
    """A checkpoint that is missing, unreadable or does not match; the message names the file."""


def atomic_save(obj, path: str | Path) -> Path:
    """torch.save to a temporary file in the same folder, then rename: never a half file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            torch.save(obj, f)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600 files
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def safe_load(path: str | Path, make_hint: str = "") -> dict:
    """torch.load(weights_only=True) with one clear error for a missing or bad file."""
    path = Path(path)
    hint = f"; make it with: {make_hint}" if make_hint else ""
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist{hint}")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # truncated, corrupted, or not a weights-only file
        raise CheckpointError(
            f"checkpoint {path} is unreadable ({type(e).__name__}: {str(e).splitlines()[0][:120]}){hint}"
        ) from None
    if not isinstance(obj, dict) or "format" not in obj:
        raise CheckpointError(f"checkpoint {path} is not a usv_marl checkpoint{hint}")
    return obj


def actor_payload(agent, task: str, obs_dim: int, obs_scale, extra: dict | None = None) -> dict:
    """The actor checkpoint of an ActorCriticAgent (any algorithm: every one has the same actor)."""
    return {
        "format": FORMAT,
        "kind": "actor",
        "task": task,
        "obs_dim": int(obs_dim),
        "low": agent.low.tolist(),
        "high": agent.high.tolist(),
        "hidden": list(agent.actor_hidden),  # the actor's widths
        "algorithm": agent.cfg.name,
        "obs_scale": [float(x) for x in obs_scale],
        "actor": {k: v.detach().cpu() for k, v in agent.actor.state_dict().items()},
        # the fixed feature map before the first layer (algorithm.pf_features); absent: none
        **({"features": agent.features} if agent.features is not None else {}),
        # the actor is odd under the mirror about the path (algorithm.pf_mirror_odd); absent: not
        **({"mirror_odd": True} if agent.mirror_odd else {}),
        **(extra or {}),
    }


MATCH = ("task", "obs_dim", "low", "high")  # what the members of an ensemble share


def actor_of(path: str | Path, make_hint: str = "") -> dict:
    """The actor (or ensemble) checkpoint in a file, which may be a stage checkpoint."""
    ck = safe_load(path, make_hint)
    return ck["actor_checkpoint"] if ck.get("kind") == "stage" else ck


def ensemble_payload(
    members: list[dict], names: list[str], extra: dict | None = None, reduce: str = "mean"
) -> dict:
    """The ensemble checkpoint of actor checkpoints ``members`` (read from files ``names``),
    which must share task, input size and action bounds; ``reduce`` is how their actions combine."""
    from usv_marl.config import check_ensemble_rule

    check_ensemble_rule(reduce)
    for name, m in zip(names, members):
        if m.get("kind") != "actor":
            raise CheckpointError(
                f"checkpoint {name} is of kind {m.get('kind')!r}: ensemble members must be actor checkpoints"
            )
        for k in MATCH:
            if m[k] != members[0][k]:
                raise CheckpointError(
                    f"ensemble: {name} has {k} = {m[k]}, {names[0]} has {members[0][k]}: members must match"
                )
    return {
        "format": FORMAT,
        "kind": "ensemble",
        **{k: members[0][k] for k in MATCH},
        "reduce": reduce,
        "members": [{k: v for k, v in m.items() if k != "card"} for m in members],
        **(extra or {}),
    }


def rebuild_actor(ck: dict, path, device="cpu"):
    """The deterministic actor an actor checkpoint describes (``path`` names it in errors)."""
    from usv_marl.agents.actor_critic import PF_FEATURES, make_actor

    features = ck.get("features")
    if features is not None and features not in PF_FEATURES:
        raise CheckpointError(
            f"checkpoint {path} has features {features!r}, not one of {', '.join(PF_FEATURES)}"
        )
    actor = make_actor(
        ck["obs_dim"],
        ck["low"],
        ck["high"],
        ck["hidden"],
        ck["obs_scale"],
        device,
        features=features,
        mirror_odd=bool(ck.get("mirror_odd", False)),
    )
    try:
        actor.load_state_dict(ck["actor"])
    except RuntimeError as e:
        raise CheckpointError(
            f"checkpoint {path} does not match the actor it describes: {str(e).splitlines()[0][:200]}"
        ) from None
    return actor


def load_actor(
    path: str | Path,
    task: str,
    obs_dim: int | tuple[int, ...],
    make_hint: str = "",
    device="cpu",
    reduce: str | None = None,
):
    """Rebuild the deterministic actor of an actor, stage or ensemble checkpoint; checks the
    task and that its input size is ``obs_dim`` (or one of them); ``reduce`` as in ``actor_from``."""
    return actor_from(actor_of(path, make_hint), path, task, obs_dim, device, reduce)


def actor_from(
    ck: dict,
    path,
    task: str,
    obs_dim: int | tuple[int, ...],
    device="cpu",
    reduce: str | None = None,
):
    """(actor, ck) of an actor or ensemble checkpoint ``ck`` read from ``path``, checked as in
    ``load_actor``; ``reduce`` replaces an ensemble's own rule (``guidance.ensemble_reduce``; a
    single actor has none to replace)."""
    from usv_marl.agents.actor_critic import EnsembleActor
    from usv_marl.config import ENSEMBLE_RULES, check_ensemble_rule

    if reduce is not None:
        check_ensemble_rule(reduce)
        if ck.get("kind") != "ensemble":
            raise CheckpointError(
                f"checkpoint {path} is a single actor, not an ensemble: guidance.ensemble_reduce needs "
                "an ensemble checkpoint or guidance.ensemble=[A.pt,B.pt,...]"
            )
    if ck.get("task") != task:
        raise CheckpointError(f"checkpoint {path} is for task {ck.get('task')!r}, not {task!r}")
    dims = (obs_dim,) if isinstance(obs_dim, int) else tuple(obs_dim)
    if int(ck["obs_dim"]) not in dims:
        gives = " or ".join(str(d) for d in dims)
        raise CheckpointError(
            f"checkpoint {path} expects observations of size {ck['obs_dim']}, this task gives {gives}"
        )
    if ck.get("kind") == "ensemble":
        rule = reduce or ck.get("reduce", "mean")
        if rule not in ENSEMBLE_RULES:
            raise CheckpointError(
                f"checkpoint {path} combines its members by {rule!r}, not one of {', '.join(ENSEMBLE_RULES)}"
            )
        actor = EnsembleActor([rebuild_actor(m, path, device) for m in ck["members"]], rule)
    else:
        actor = rebuild_actor(ck, path, device)
    actor.eval()
    return actor, ck

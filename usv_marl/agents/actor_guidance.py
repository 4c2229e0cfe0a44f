"""A trained PFACN actor as a path-following guidance law (``guidance=ddpg``)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
from tensordict import TensorDict

from usv_marl.geometry import PF_OBSERVATION, PF_OBSERVATION_INTEGRAL, pf_observation

PRETRAINED = Path(__file__).resolve().parents[1] / "pretrained"
PFACN_PATH = PRETRAINED / "pfacn.pt"
MAKE_PFACN = "make pretrained"
# the sizes a PFACN checkpoint's input can have: the letter's X_PF, or X_PF with y_int
PF_OBS_DIMS = (len(PF_OBSERVATION), len(PF_OBSERVATION_INTEGRAL))


def reads_integral(obs_dim: int) -> bool:
    """Whether a PFACN with inputs of size obs_dim takes y_int as its seventh input."""
    return int(obs_dim) == len(PF_OBSERVATION_INTEGRAL)


@dataclass
class ActorGuidance:
    """r_d = actor(X_PF): the deterministic PFACN, applied to a batch of vessels.

    With ``integral`` the actor's seventh input is the y_int the task keeps (``FleetTask``,
    passed by ``usv_marl.rollout``), as in training."""

    actor: torch.nn.Module
    integral: bool = False

    def reset(self, batch_shape, device, dtype) -> None:
        self.actor.to(device)
        self.dtype = dtype

    def restart(self, mask: torch.Tensor) -> None:
        """Nothing to restart: the actor has no state (the task restarts y_int at a switch)."""

    @torch.no_grad()
    def __call__(self, e, s, gamma_p, end, dt, y_int=None):
        if self.integral and y_int is None:
            raise ValueError("this PFACN reads y_int: run it on a task with pf_integral=True")
        obs = pf_observation(e, y_int if self.integral else None).float()
        td = self.actor(TensorDict({"observation": obs}, batch_size=obs.shape[:-1]))
        return td["action"][..., 0].to(self.dtype)


def load_pf_actor(checkpoint: str | Path | None = None, device="cpu", reduce: str | None = None):
    """(actor, its checkpoint) of the shipped PFACN, or of the checkpoint given; ``reduce``
    (``guidance.ensemble_reduce``) replaces an ensemble checkpoint's rule (a single actor has none)."""
    from usv_marl.agents.checkpoint import load_actor

    path = Path(checkpoint) if checkpoint else PFACN_PATH
    hint = MAKE_PFACN if not checkpoint else "python -m usv_marl.train +experiment=pf_target"
    return load_actor(path, "path_following", PF_OBS_DIMS, hint, device, reduce)


def pf_ensemble_payload(checkpoints, extra: dict | None = None, reduce: str = "mean") -> dict:
    """The ensemble checkpoint of several PFACN actor (or stage) checkpoint files."""
    from usv_marl.agents.checkpoint import actor_of, ensemble_payload

    names = [str(p) for p in checkpoints]
    return ensemble_payload(
        [actor_of(p, "python -m usv_marl.train +experiment=pf_target") for p in names],
        names,
        extra,
        reduce,
    )


def load_pf_ensemble(checkpoints, device="cpu", reduce: str = "mean"):
    """(EnsembleActor, its checkpoint) of several PFACN checkpoint files (``guidance.ensemble``)."""
    from usv_marl.agents.checkpoint import actor_from

    return actor_from(
        pf_ensemble_payload(checkpoints, reduce=reduce),
        checkpoints[0],
        "path_following",
        PF_OBS_DIMS,
        device,
    )


def load_pf_guidance(
    checkpoint: str | Path | None = None, ensemble=(), reduce: str | None = None
) -> ActorGuidance:
    """The PFACN guidance law: the shipped policy, ``checkpoint``, or ``ensemble`` (their mean
    unless ``reduce``, which also replaces an ensemble checkpoint's own rule)."""
    if ensemble:
        actor, ck = load_pf_ensemble(list(ensemble), reduce=reduce or "mean")
    else:
        actor, ck = load_pf_actor(checkpoint, reduce=reduce)
    return ActorGuidance(actor, reads_integral(ck["obs_dim"]))


@dataclass
class ActorHeading:
    """The PFACN as the heading policy of the formation task: r_d = actor(X_PF(errors)).

    With ``integral`` the task passes each vehicle's y_int as well (``FleetTask`` keeps it)."""

    actor: torch.nn.Module
    integral: bool = False

    @torch.no_grad()
    def __call__(self, e, y_int=None):
        obs = pf_observation(e, y_int if self.integral else None).float()
        return self.actor(TensorDict({"observation": obs}, batch_size=obs.shape[:-1]))["action"][
            ..., 0
        ]


def load_pf_heading(checkpoint: str | Path | None = None, device="cpu") -> ActorHeading:
    """The PFACN of ``checkpoint`` (the shipped one if None), frozen, as the formation task's
    heading policy: what a formation stage trains with and its studies run."""
    actor, ck = load_pf_actor(checkpoint, device)
    for p in actor.parameters():
        p.requires_grad_(False)
    return ActorHeading(actor, reads_integral(ck["obs_dim"]))


FACN_PATH = PRETRAINED / "facn.pt"
MAKE_FACN = "make pretrained-formation"


@dataclass
class FACNSpeed:
    """u_DRL = FACN(X_F): one shared actor applied to every follower."""

    actor: torch.nn.Module

    @torch.no_grad()
    def __call__(self, obs_f):
        return self.actor(TensorDict({"observation": obs_f.float()}, batch_size=obs_f.shape[:-1]))[
            "action"
        ][..., 0]

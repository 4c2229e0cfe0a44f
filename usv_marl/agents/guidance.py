"""A trained PFACN actor as a path-following guidance law (``guidance=ddpg``)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
from tensordict import TensorDict

from usv_marl.geometry import pf_observation

PRETRAINED = Path(__file__).resolve().parents[1] / "pretrained"
PFACN_PATH = PRETRAINED / "pfacn.pt"
MAKE_PFACN = "make pretrained"


@dataclass
class ActorGuidance:
    """r_d = actor(X_PF): the deterministic PFACN, applied to a batch of vessels."""

    actor: torch.nn.Module

    def reset(self, batch_shape, device, dtype) -> None:
        self.actor.to(device)
        self.dtype = dtype

    @torch.no_grad()
    def __call__(self, e, s, gamma_p, end, dt):
        obs = pf_observation(e).float()
        td = self.actor(TensorDict({"observation": obs}, batch_size=obs.shape[:-1]))
        return td["action"][..., 0].to(self.dtype)


def load_pf_guidance(checkpoint: str | Path | None = None) -> ActorGuidance:
    from usv_marl.agents.checkpoint import load_actor

    path = Path(checkpoint) if checkpoint else PFACN_PATH
    actor, _ = load_actor(path, "path_following", 6, MAKE_PFACN if not checkpoint else "python -m usv_marl.train +experiment=pf_target")
    return ActorGuidance(actor)


@dataclass
class ActorHeading:
    """The PFACN as the heading policy of the formation task: r_d = actor(X_PF(errors))."""

    actor: torch.nn.Module

    @torch.no_grad()
    def __call__(self, e):
        obs = pf_observation(e).float()
        return self.actor(TensorDict({"observation": obs}, batch_size=obs.shape[:-1]))["action"][..., 0]


FACN_PATH = PRETRAINED / "facn.pt"
MAKE_FACN = "make pretrained-formation"


@dataclass
class FACNSpeed:
    """u_DRL = FACN(X_F): one shared actor applied to every follower."""

    actor: torch.nn.Module

    @torch.no_grad()
    def __call__(self, obs_f):
        return self.actor(TensorDict({"observation": obs_f.float()}, batch_size=obs_f.shape[:-1]))["action"][..., 0]

"""A jump-start from a classical law (``algorithm.prior``; not in the letter, docs/training.md).

A path-following stage from scratch can start from a guidance law that is a static function of
X_PF (course-based LOS): it acts with the law plus exploration noise while the replay buffer
fills, fits the actor to the law on the observations it collected (behaviour cloning), and lets
the critic learn the value of that policy before the actor's own updates begin. The actor stays
an ordinary PFACN: the same network, checkpoint and ``guidance=ddpg`` as without a prior.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDict
from torch import Tensor

from usv_marl.config import GuidanceConfig
from usv_marl.geometry import observed_errors
from usv_marl.guidance import GuidanceLaw, make_guidance


@dataclass
class ObservationLaw:
    """r_d = law(X_PF): a stateless guidance law applied to observations (..., D) whose columns
    are named ``names`` (``FleetTask.pf_obs_names``); returns actions (..., 1)."""

    law: GuidanceLaw
    names: tuple[str, ...]

    @classmethod
    def named(cls, name: str, names: tuple[str, ...], **gains) -> ObservationLaw:
        """The law ``name`` (``guidance=name``) with its defaults, or with ``gains`` (keys of
        GuidanceConfig, e.g. ``k_chi``) instead of them."""
        return cls(make_guidance(GuidanceConfig(name=name, **gains)), tuple(names))

    def __call__(self, obs: Tensor) -> Tensor:
        r_d, _ = self.law.step(None, observed_errors(obs, self.names), None, None, None, 0.0)
        return r_d.unsqueeze(-1)


def imitate(agent, sample: Callable[[], TensorDict], target: ObservationLaw, steps: int) -> float:
    """Fit the agent's actor to ``target`` by ``steps`` Adam steps of the mean squared error on
    the observations of ``sample()`` batches, then copy it into the target actor. Returns the
    last batch's loss (rad^2/s^2)."""
    params = agent.loss.actor_network_params
    opt = torch.optim.Adam(params.flatten_keys().values(), lr=agent.cfg.critic_lr)
    loss = torch.zeros(())
    for _ in range(steps):
        obs = sample()["observation"]
        out = agent.actor(TensorDict({"observation": obs}, batch_size=obs.shape[:-1]))["action"]
        loss = torch.nn.functional.mse_loss(out, target(obs).to(out.dtype))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
    with torch.no_grad():
        tgt = agent.loss.target_actor_network_params
        for t, s in zip(tgt.flatten_keys().values(), params.flatten_keys().values(), strict=True):
            t.data.copy_(s.data)
    return float(loss.detach())

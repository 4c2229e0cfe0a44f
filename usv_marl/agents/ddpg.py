"""DDPG (Lillicrap et al. 2016) on TorchRL: the PFACN and FACN actor-critics of the letter.

Actor and critic have two hidden layers of 400 and 300 ReLU units; the actor ends in
tanh scaled to the action bounds, the critic is linear. Losses, target networks and the
soft update are TorchRL's (``DDPGLoss``, ``SoftUpdate``, stepped by ``ForeachSoftUpdate``
with one foreach lerp); exploration is TorchRL's
``AdditiveGaussianModule`` or ``OrnsteinUhlenbeckProcessModule``, annealed.

Observations are divided by a fixed, documented scale before the first layer (part of
the actor, so a shipped actor carries it): the letter does not say how it normalised
inputs, and x_e spans about 100 m while psi_e spans about 3 rad.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.data import Bounded
from torchrl.modules import MLP, AdditiveGaussianModule, OrnsteinUhlenbeckProcessModule, TanhModule, ValueOperator
from torchrl.objectives import DDPGLoss, SoftUpdate

from usv_marl.config import AgentConfig, check_ensemble_rule


def make_adam(params, lr: float, cfg: AgentConfig, device, weight_decay: float = 0.0) -> torch.optim.Adam:
    """Adam for one network, with PyTorch's multi-tensor (``foreach``) implementation: on CPU
    PyTorch defaults to a loop over the parameter tensors, and ``foreach`` takes bit for bit the
    same steps in fewer, larger ops (tests/test_train.py; 0.58 against 0.73 ms per critic step
    here). With ``cfg.fused_adam`` (opt-in) PyTorch's fused kernel where it exists (cpu, cuda):
    the same update rule in one kernel (0.25 ms), rounded differently, so a run with it is not
    bit-identical to one without (docs/training.md)."""
    fused = bool(cfg.fused_adam) and torch.device(device).type in ("cpu", "cuda")
    return torch.optim.Adam(params, lr=lr, weight_decay=weight_decay, fused=fused or None, foreach=None if fused else True)


class ForeachSoftUpdate(SoftUpdate):
    """TorchRL's ``SoftUpdate`` (its discovery of the loss's target parameters and its checks),
    stepped with one ``torch._foreach_lerp_`` over the parameter tensors: target <- target +
    tau (source - target), the same rule, without walking the nested TensorDicts of both
    networks on every update (measured here: 0.06 against 0.56 ms per step). The cached tensors
    are the loss's own: ``load_state_dict`` copies into them in place (tests/test_train.py);
    whatever replaces them (``loss.to(...)``, ``load_state_dict(assign=True)``) needs a new
    updater. The agent never does either: it is built on its device."""

    def init_(self) -> None:
        super().init_()  # copies source -> target and keeps the distinct (trainable) pairs
        src, tgt = [], []
        for key, source in self._sources.items(True, True):
            key = key if isinstance(key, tuple) else (key,)
            src.append(source.data)
            tgt.append(self._targets.get(("target_" + key[0], *key[1:])).data)
        self._pairs = (tgt, src)

    @torch.no_grad()
    def step(self) -> None:
        tgt, src = self._pairs
        torch._foreach_lerp_(tgt, src, 1 - self.eps)


class ObsScale(nn.Module):
    """x / scale, a fixed input normalisation that travels with the actor."""

    def __init__(self, scale):
        super().__init__()
        self.register_buffer("scale", torch.as_tensor(scale, dtype=torch.float32))

    def forward(self, x):
        return x / self.scale


def _mlp(in_dim: int, out_dim: int, hidden, scale=None) -> nn.Module:
    net = MLP(in_features=in_dim, out_features=out_dim, num_cells=list(hidden), activation_class=nn.ReLU)
    return net if scale is None else nn.Sequential(ObsScale(scale), net)


def make_actor(obs_dim: int, low, high, hidden=(400, 300), obs_scale=None, device="cpu", key="observation") -> TensorDictSequential:
    """Deterministic actor: observation -> tanh-scaled action in [low, high]."""
    low = torch.as_tensor(low, dtype=torch.float32).reshape(-1)
    high = torch.as_tensor(high, dtype=torch.float32).reshape(-1)
    act_dim = low.numel()
    body = TensorDictModule(_mlp(obs_dim, act_dim, hidden, obs_scale), in_keys=[key], out_keys=["param"])
    squash = TanhModule(in_keys=["param"], out_keys=["action"], low=low, high=high)
    return TensorDictSequential(body, squash).to(device)


class EnsembleActor(nn.Module):
    """The action of K deterministic actors of one task together (a seed ensemble; beyond the
    letter): ``reduce="mean"``, action = (1/K) sum_k actor_k(observation), or ``"median"``, their
    per-step median (element-wise; the mean of the two middle actions when K is even), which,
    whatever up to (K - 1) // 2 members command, stays within the range of the others' commands.
    Each member's tanh output lies in [low, high], so both do too."""

    def __init__(self, actors, reduce: str = "mean"):
        super().__init__()
        check_ensemble_rule(reduce)
        self.members = nn.ModuleList(actors)
        self.reduce = reduce

    def forward(self, td: TensorDict) -> TensorDict:
        obs = td.select("observation")
        a = torch.stack([m(obs.clone())["action"] for m in self.members])
        td["action"] = a.mean(0) if self.reduce == "mean" else a.quantile(0.5, dim=0)
        return td


class _Critic(nn.Module):
    def __init__(self, obs_dim, act_dim, hidden, obs_scale, act_scale):
        super().__init__()
        self.obs = ObsScale(obs_scale if obs_scale is not None else torch.ones(obs_dim))
        self.act = ObsScale(act_scale)
        self.net = MLP(in_features=obs_dim + act_dim, out_features=1, num_cells=list(hidden), activation_class=nn.ReLU)

    def forward(self, obs, action):
        return self.net(torch.cat([self.obs(obs), self.act(action)], -1))


def make_critic(obs_dim: int, low, high, hidden=(400, 300), obs_scale=None, device="cpu") -> ValueOperator:
    """Q(observation, action) with a linear output."""
    low = torch.as_tensor(low, dtype=torch.float32).reshape(-1)
    high = torch.as_tensor(high, dtype=torch.float32).reshape(-1)
    act_scale = torch.maximum(high.abs(), low.abs())
    net = _Critic(obs_dim, low.numel(), hidden, obs_scale, act_scale)
    return ValueOperator(net, in_keys=["observation", "action"], out_keys=["state_action_value"]).to(device)


class DDPGAgent:
    """Actor, critic, TorchRL's DDPG loss with target networks, optimisers and exploration."""

    def __init__(self, cfg: AgentConfig, obs_dim: int, low, high, obs_scale=None, device="cpu"):
        self.cfg = cfg
        self.device = torch.device(device)
        self.low = torch.as_tensor(low, dtype=torch.float32).reshape(-1)
        self.high = torch.as_tensor(high, dtype=torch.float32).reshape(-1)
        self.actor = make_actor(obs_dim, self.low, self.high, cfg.hidden, obs_scale, device)
        self.critic = make_critic(obs_dim, self.low, self.high, cfg.hidden, obs_scale, device)
        self.loss = DDPGLoss(self.actor, self.critic, delay_actor=True, delay_value=True)
        self.loss.make_value_estimator(gamma=cfg.gamma)
        self.target = ForeachSoftUpdate(self.loss, tau=cfg.tau)
        self.opt_actor = make_adam(self.loss.actor_network_params.flatten_keys().values(), cfg.actor_lr, cfg, device)
        self.opt_critic = make_adam(
            self.loss.value_network_params.flatten_keys().values(), cfg.critic_lr, cfg, device, cfg.weight_decay
        )
        spec = Bounded(low=self.low, high=self.high, shape=self.low.shape, device=self.device)
        half = float((self.high - self.low).max() / 2)
        if cfg.noise == "gaussian":
            self.noise = AdditiveGaussianModule(
                spec, sigma_init=cfg.sigma_init * half, sigma_end=cfg.sigma_end * half,
                annealing_num_steps=max(1, cfg.annealing_frames), device=self.device,
            )  # fmt: skip
        elif cfg.noise == "ou":
            self.noise = OrnsteinUhlenbeckProcessModule(
                spec, theta=cfg.ou_theta, sigma=cfg.sigma_init * half, sigma_min=cfg.sigma_end * half,
                annealing_num_steps=max(1, cfg.annealing_frames), device=self.device,
            )  # fmt: skip
        else:
            raise ValueError(f"agent.noise: unknown {cfg.noise!r} (known: gaussian, ou)")
        self.explore = TensorDictSequential(self.actor, self.noise)
        # the loss forward (both networks, targets, TD target) as one compiled graph, or eager
        self._loss = torch.compile(self.loss) if getattr(cfg, "compile", False) else self.loss

    def exploration_scale(self) -> float:
        s = getattr(self.noise, "sigma", None)
        if s is None:
            s = getattr(self.noise, "eps", torch.tensor(0.0))
        return float(s)

    def update(self, batch: TensorDict) -> dict[str, float]:
        """One critic step, one actor step and a soft target update.

        DDPGLoss detaches the critic in the actor loss and the actor in the value loss, so
        one backward of their sum gives each network exactly its own gradient."""
        losses = self._loss(batch)
        self.opt_critic.zero_grad(set_to_none=True)
        self.opt_actor.zero_grad(set_to_none=True)
        (losses["loss_value"] + losses["loss_actor"]).backward()
        self.opt_critic.step()
        self.opt_actor.step()
        self.target.step()
        return losses

    def state_dict(self) -> dict:
        return {
            "loss": self.loss.state_dict(),
            "opt_actor": self.opt_actor.state_dict(),
            "opt_critic": self.opt_critic.state_dict(),
            "noise": self.noise.state_dict(),
        }

    def load_state_dict(self, sd: dict) -> None:
        self.loss.load_state_dict(sd["loss"])
        for opt, key in ((self.opt_actor, "opt_actor"), (self.opt_critic, "opt_critic")):
            kernel = {k: opt.defaults[k] for k in ("fused", "foreach")}
            opt.load_state_dict(sd[key])
            for group in opt.param_groups:  # the saved groups carry their run's kernel flags: keep this config's
                group.update(kernel)
        self.noise.load_state_dict(sd["noise"])

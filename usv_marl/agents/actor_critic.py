"""Deterministic actor-critics on TorchRL: the PFACN and FACN of the letter.

One agent class, ``ActorCriticAgent``, runs every algorithm of ``conf/algorithm``; the
algorithm is data (``ALGORITHMS``: which TorchRL loss, and its keys), never a branch of
the training loop:

- ``ddpg`` (Lillicrap et al. 2016, the letter's method): TorchRL's ``DDPGLoss``, one
  critic, actor and targets updated every step.
- ``td3`` (Fujimoto et al. 2018): TorchRL's ``TD3Loss``, twin critics (the target is the
  smaller of the two), target policy smoothing (clipped Gaussian noise on the target
  action) and the actor and targets updated every ``policy_delay`` critic steps.

Actor and critic have two hidden layers of 400 and 300 ReLU units by default; the actor
ends in tanh scaled to the action bounds, the critic is linear (``critic_layer_norm``
puts a LayerNorm after each hidden layer of the critic). Target networks and the soft
update are TorchRL's (``SoftUpdate``, stepped by ``ForeachSoftUpdate`` with one foreach
lerp); exploration is TorchRL's ``AdditiveGaussianModule`` or
``OrnsteinUhlenbeckProcessModule``, annealed.

Observations are divided by a fixed, documented scale before the first layer (part of
the actor, so a shipped actor carries it): the letter does not say how it normalised
inputs, and x_e spans about 100 m while psi_e spans about 3 rad.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import Tensor, nn
from torchrl.data import Bounded
from torchrl.modules import (
    MLP,
    AdditiveGaussianModule,
    OrnsteinUhlenbeckProcessModule,
    TanhModule,
    ValueOperator,
)
from torchrl.objectives import DDPGLoss, LossModule, SoftUpdate, TD3Loss

from usv_marl.compilation import TracedInPlace
from usv_marl.config import AlgorithmConfig, GuidanceConfig, check_ensemble_rule
from usv_marl.geometry import (
    PF_OBSERVATION,
    course_error,
    los_course,
    observed_errors,
    pf_mirror,
)

# a transition's observation one control period later, kept beside n-step "next" observations
# when the actor pays for the rate of its command (algorithm.actor_rate_penalty; NStep)
NEXT_STEP_OBSERVATION = "next_step_observation"
# the perturbation of a batch's observations for the spatial penalty (algorithm.actor_spatial_penalty)
SPATIAL_NOISE = "spatial_noise"


def make_adam(
    params, lr: float, cfg: AlgorithmConfig, device, weight_decay: float = 0.0
) -> torch.optim.Adam:
    """Adam for one network, with PyTorch's multi-tensor (``foreach``) implementation: on CPU
    PyTorch defaults to a loop over the parameter tensors, and ``foreach`` takes bit for bit the
    same steps in fewer, larger ops (tests/test_train.py). With ``cfg.fused_adam`` (opt-in)
    PyTorch's fused kernel where it exists (cpu, cuda): the same update rule in one kernel,
    rounded differently, so a run with it is not bit-identical to one without."""
    fused = bool(cfg.fused_adam) and torch.device(device).type in ("cpu", "cuda")
    return torch.optim.Adam(
        params,
        lr=lr,
        weight_decay=weight_decay,
        fused=fused or None,
        foreach=None if fused else True,
    )


class ForeachSoftUpdate(SoftUpdate):
    """TorchRL's ``SoftUpdate`` (its discovery of the loss's target parameters and its checks),
    stepped with one ``torch._foreach_lerp_`` over the parameter tensors: target <- target +
    tau (source - target), the same rule, without walking the nested TensorDicts of both
    networks on every update (the bench's `ddpg_update_breakdown_ms`). The cached tensors
    are the loss's own: ``load_state_dict`` copies into them in place (tests/test_train.py);
    whatever replaces them (``loss.to(...)``, ``load_state_dict(assign=True)``) needs a new
    updater. The agent never does either: it is built on its device."""

    def init_(self) -> None:
        super().init_()  # copies source -> target and keeps the distinct (trainable) pairs
        src, tgt = [], []
        for key, source in self._sources.items(True, True):
            key = key if isinstance(key, tuple) else (key,)
            src.append(source)  # the loss's own tensors, not .data aliases: a traced update
            tgt.append(self._targets.get(("target_" + key[0], *key[1:])))  # sees them as inputs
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


class CourseFeatures(nn.Module):
    """[X_PF, chi_e, chi_d]: a path-following observation (..., D) with two course angles
    appended (rad), the course error chi_e = atan2(y_e_dot, |x_e_dot|) and LOS's desired course
    chi_d = -atan(y_e / Delta) with CLOS's look-ahead Delta (``geometry.course_error``,
    ``geometry.los_course``; ``algorithm.pf_features=course``, not in the letter,
    docs/training.md). A fixed map with no parameters: the network still reads X_PF only, and
    course-based LOS, k_chi (chi_d - chi_e), is linear in its two outputs at every speed."""

    size = 2  # columns appended
    dropped: tuple[str, ...] = ()  # X_PF's columns it leaves out
    critic: str | None = None  # the critic's map, when it is another (PF_FEATURES)
    delta = GuidanceConfig.delta  # m

    def forward(self, x: Tensor) -> Tensor:
        col = PF_OBSERVATION.index  # y_int, when there is one, comes after these six
        chi_e = course_error(x[..., col("y_e_dot")], x[..., col("x_e_dot")])
        chi_d = los_course(x[..., col("y_e")], self.delta)
        return torch.cat([x, chi_e.unsqueeze(-1), chi_d.unsqueeze(-1)], -1)


class HeadingFreeCourseFeatures(CourseFeatures):
    """[X_PF without psi_e, chi_e, chi_d]: ``CourseFeatures`` less the heading error
    (``algorithm.pf_features=course_heading_free``, not in the letter, docs/training.md). The
    actor then reads the course, never the heading, so it cannot lean on psi_e, which carries
    the crab angle of the current: like course-based LOS, every current meets one and the same
    law. Its critic reads ``critic``'s map (X_PF with psi_e): the value of a state does depend on
    the heading."""

    dropped = ("psi_e",)
    critic = "course"
    drop_index = tuple(PF_OBSERVATION.index(name) for name in dropped)

    def forward(self, x: Tensor) -> Tensor:
        out = super().forward(x)
        return out[..., [i for i in range(out.shape[-1]) if i not in self.drop_index]]


# algorithm.pf_features: the fixed feature maps a path-following network may start with
PF_FEATURES = {"course": CourseFeatures, "course_heading_free": HeadingFreeCourseFeatures}


def _inputs(
    obs_dim: int, scale, features: str | None, critic: bool = False
) -> tuple[nn.Module, int]:
    """The fixed front of a network: the feature map (if any; a critic's is the map's
    ``critic`` map where it names one), then the division by ``scale`` (of the columns it keeps;
    the features' columns, in rad, by 1); returns it and the width it hands on."""
    scale = [1.0] * obs_dim if scale is None else list(scale)
    if features is None:
        return ObsScale(scale), obs_dim
    cls = PF_FEATURES[features]
    f = PF_FEATURES[cls.critic or features]() if critic else cls()
    kept = [s for name, s in zip(PF_OBSERVATION, scale) if name not in f.dropped]
    scale = kept + scale[len(PF_OBSERVATION) :]  # y_int's, where there is one, after the six
    return nn.Sequential(f, ObsScale(scale + [1.0] * f.size)), len(scale) + f.size


class MirrorOdd(nn.Sequential):
    """g(X) = (f(X) - f(M X)) / 2 for the network f = (front, net): odd under the mirror M about
    the path, g(M X) = -g(X) exactly, so the tanh-squashed command is too (the bounds are
    +-r_max), as for LOS and CLOS (``algorithm.pf_mirror_odd``, not in the letter; docs/model.md,
    "A mirror-odd PFACN"). With an input scale or a feature map in front (a PFACN always has one)
    f's parameters and their names are the plain actor's, so a plain checkpoint's weights load
    into it. M is a buffer, not a parameter: it is not in the actor checkpoint (its
    ``mirror_odd`` flag rebuilds it), though a stage checkpoint's loss state carries it."""

    def __init__(self, front: nn.Module, net: nn.Module, mirror):
        super().__init__(front, net)
        self.register_buffer("mirror", torch.as_tensor(mirror, dtype=torch.float32), False)

    def forward(self, x: Tensor) -> Tensor:
        return 0.5 * (super().forward(x) - super().forward(x * self.mirror))


def _mlp(
    in_dim: int,
    out_dim: int,
    hidden,
    scale=None,
    features: str | None = None,
    mirror_odd: bool = False,
) -> nn.Module:
    if scale is None and features is None and not mirror_odd:
        front, width = None, in_dim
    else:
        front, width = _inputs(in_dim, scale, features)
    net = MLP(
        in_features=width, out_features=out_dim, num_cells=list(hidden), activation_class=nn.ReLU
    )
    if mirror_odd:
        return MirrorOdd(front, net, pf_mirror(in_dim))
    return net if front is None else nn.Sequential(front, net)


def make_actor(
    obs_dim: int,
    low,
    high,
    hidden=(400, 300),
    obs_scale=None,
    device="cpu",
    key="observation",
    features: str | None = None,
    mirror_odd: bool = False,
) -> TensorDictSequential:
    """Deterministic actor: observation -> tanh-scaled action in [low, high]; ``features``
    (``PF_FEATURES``) puts a fixed feature map before the first layer; ``mirror_odd`` makes a
    PFACN odd under the mirror about the path (``MirrorOdd``; needs bounds symmetric about 0)."""
    low = torch.as_tensor(low, dtype=torch.float32).reshape(-1)
    high = torch.as_tensor(high, dtype=torch.float32).reshape(-1)
    if mirror_odd and not torch.equal(low, -high):
        raise ValueError(f"a mirror-odd actor needs bounds -high = low, got {low} and {high}")
    act_dim = low.numel()
    body = TensorDictModule(
        _mlp(obs_dim, act_dim, hidden, obs_scale, features, mirror_odd),
        in_keys=[key],
        out_keys=["param"],
    )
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


# the command of the step before (the env's info "r_d", docs/envs.md): an input of the critic
# with ``algorithm.critic_previous_action``, not of the actor
PREVIOUS_ACTION = ("info", "r_d")


class _Critic(nn.Module):
    """Q(observation, [previous action,] action): the inputs scaled and concatenated."""

    def __init__(
        self,
        obs_dim,
        act_dim,
        hidden,
        obs_scale,
        act_scale,
        layer_norm: bool = False,
        previous_action: bool = False,
        features: str | None = None,
    ):
        super().__init__()
        self.obs, width = _inputs(obs_dim, obs_scale, features, critic=True)
        self.act = ObsScale(act_scale)
        self.previous_action = previous_action
        norm = (
            dict(norm_class=nn.LayerNorm, norm_kwargs=[{"normalized_shape": h} for h in hidden])
            if layer_norm
            else {}
        )
        self.net = MLP(
            in_features=width + act_dim * (2 if previous_action else 1),
            out_features=1,
            num_cells=list(hidden),
            activation_class=nn.ReLU,
            **norm,
        )

    def forward(self, obs, *actions):
        # actions: (previous action of shape (..., ) from the info, action) or (action,)
        if self.previous_action:
            prev, action = actions
            acts = [self.act(prev.unsqueeze(-1)), self.act(action)]
        else:
            acts = [self.act(actions[0])]
        return self.net(torch.cat([self.obs(obs), *acts], -1))


def make_critic(
    obs_dim: int,
    low,
    high,
    hidden=(400, 300),
    obs_scale=None,
    device="cpu",
    layer_norm=False,
    previous_action=False,
    features: str | None = None,
) -> ValueOperator:
    """Q(observation, action) with a linear output (LayerNorm after each hidden layer with
    ``layer_norm``); with ``previous_action`` Q(observation, previous action, action), the
    previous action read from ``PREVIOUS_ACTION`` (an asymmetric critic: the actor does not
    see it); ``features`` as in ``make_actor``."""
    low = torch.as_tensor(low, dtype=torch.float32).reshape(-1)
    high = torch.as_tensor(high, dtype=torch.float32).reshape(-1)
    act_scale = torch.maximum(high.abs(), low.abs())
    net = _Critic(
        obs_dim, low.numel(), hidden, obs_scale, act_scale, layer_norm, previous_action, features
    )
    keys = ["observation", *([PREVIOUS_ACTION] if previous_action else []), "action"]
    return ValueOperator(net, in_keys=keys, out_keys=["state_action_value"]).to(device)


@dataclass(frozen=True)
class Algorithm:
    """What differs between the algorithms of ``conf/algorithm``: the TorchRL loss, built from
    the actor, the critic and the config, and the names of its critic parameters and loss."""

    build_loss: Callable[[nn.Module, nn.Module, AlgorithmConfig, Bounded], LossModule]
    critic_params: str  # the loss's attribute holding the critic's (or critics') parameters
    critic_loss: str  # the key of the critic's loss in the loss's output


def _ddpg_loss(actor, critic, cfg, spec) -> LossModule:
    return DDPGLoss(actor, critic, delay_actor=True, delay_value=True)


def _td3_loss(actor, critic, cfg, spec) -> LossModule:
    # target smoothing noise in the units of the action
    half = float((spec.high - spec.low).max() / 2)
    return TD3Loss(
        actor,
        critic,
        action_spec=spec,
        num_qvalue_nets=2,
        policy_noise=cfg.target_noise * half,
        noise_clip=cfg.target_noise_clip * half,
        loss_function="l2",
        delay_actor=True,
        delay_qvalue=True,
    )


ALGORITHMS = {
    "ddpg": Algorithm(_ddpg_loss, "value_network_params", "loss_value"),
    "td3": Algorithm(_td3_loss, "qvalue_network_params", "loss_qvalue"),
}


class ActorCriticAgent:
    """Actor, critic(s), the algorithm's TorchRL loss with target networks, optimisers and
    exploration. ``update`` is the same for every algorithm: a critic step each call, and an
    actor step and a soft target update every ``cfg.policy_delay`` calls (1 for DDPG)."""

    def __init__(
        self,
        cfg: AlgorithmConfig,
        obs_dim: int,
        low,
        high,
        obs_scale=None,
        device="cpu",
        critic_previous_action: bool = False,
        control_period: float | None = None,
        features: str | None = None,
        mirror_odd: bool = False,
    ):
        self.cfg = cfg
        self.features = features  # PF_FEATURES: both networks' fixed feature map, None: none
        self.mirror_odd = bool(mirror_odd)  # the actor is MirrorOdd (a PFACN)
        if cfg.actor_rate_penalty > 0 and not (control_period and control_period > 0):
            raise ValueError(
                "algorithm.actor_rate_penalty needs the control period (ActorCriticAgent's "
                f"control_period, sim.dt), got {control_period!r}"
            )
        self.control_period = control_period
        # the actor's widths: algorithm.actor_hidden, else the critic's (algorithm.hidden)
        self.actor_hidden = list(cfg.actor_hidden or cfg.hidden)
        self.algorithm = ALGORITHMS[cfg.name]
        self.device = torch.device(device)
        self.low = torch.as_tensor(low, dtype=torch.float32).reshape(-1)
        self.high = torch.as_tensor(high, dtype=torch.float32).reshape(-1)
        spec = Bounded(low=self.low, high=self.high, shape=self.low.shape, device=self.device)
        self.actor = make_actor(
            obs_dim,
            self.low,
            self.high,
            self.actor_hidden,
            obs_scale,
            device,
            features=features,
            mirror_odd=mirror_odd,
        )
        self.critic = make_critic(
            obs_dim,
            self.low,
            self.high,
            cfg.hidden,
            obs_scale,
            device,
            cfg.critic_layer_norm,
            critic_previous_action,
            features,
        )
        self.loss = self.algorithm.build_loss(self.actor, self.critic, cfg, spec)
        self.loss.make_value_estimator(gamma=cfg.gamma)
        self.target = ForeachSoftUpdate(self.loss, tau=cfg.tau)
        self.opt_actor = make_adam(
            self.loss.actor_network_params.flatten_keys().values(), cfg.actor_lr, cfg, device
        )
        critic_params = getattr(self.loss, self.algorithm.critic_params)
        self.opt_critic = make_adam(
            critic_params.flatten_keys().values(), cfg.critic_lr, cfg, device, cfg.weight_decay
        )
        self.critic_steps = 0
        half = float((self.high - self.low).max() / 2)
        if cfg.noise == "gaussian":
            self.noise = AdditiveGaussianModule(
                spec,
                sigma_init=cfg.sigma_init * half,
                sigma_end=cfg.sigma_end * half,
                annealing_num_steps=max(1, cfg.annealing_frames),
                device=self.device,
            )
        elif cfg.noise == "ou":
            self.noise = OrnsteinUhlenbeckProcessModule(
                spec,
                theta=cfg.ou_theta,
                sigma=cfg.sigma_init * half,
                sigma_min=cfg.sigma_end * half,
                annealing_num_steps=max(1, cfg.annealing_frames),
                device=self.device,
            )
        else:
            raise ValueError(f"algorithm.noise: unknown {cfg.noise!r} (known: gaussian, ou)")
        self.explore = TensorDictSequential(self.actor, self.noise)
        # a frozen actor the actor's updates are pulled toward (anchor_to), None: off
        self.anchor: nn.Module | None = None
        self.anchor_weight = 0.0
        # (law, weight, width) of the pull toward a classical law (pull_to), None: off
        self.pull: tuple | None = None
        self._half = ((self.high - self.low) / 2).to(self.device)  # the action's half-ranges
        # the inputs' scales, for the spatial penalty's noise (algorithm.actor_spatial_sigma)
        scale = [1.0] * obs_dim if obs_scale is None else list(obs_scale)
        sigma = [float(cfg.actor_spatial_sigma) * s for s in scale]
        self._obs_noise = torch.tensor(sigma, dtype=torch.float32, device=self.device)
        # a Polyak average of the actor's weights (algorithm.actor_average_rate), None: off
        self.average: nn.Module | None = None
        if cfg.actor_average_rate > 0:
            self.average = copy.deepcopy(self.actor).requires_grad_(False)
            # (average, actor) parameter lists, held once: load_state_dict copies into them
            self._average_pairs = (list(self.average.parameters()), list(self.actor.parameters()))
        # the factor on the actor's Adam steps (algorithm.actor_lr_decay; set_actor_lr_scale),
        # a tensor that a compiled update reads; None: off, every step at actor_lr
        self._actor_lr_scale: Tensor | None = None
        if cfg.actor_lr_decay > 0:
            self._actor_lr_scale = torch.ones((), device=self.device)
        # the whole update (losses, backward, optimiser steps, target update) traced and
        # compiled once, or eager
        self._traced = self._make_traced() if cfg.compile else None

    def anchor_to(self, weight: float) -> None:
        """Pull the actor toward a frozen copy of itself as it is now (a transferred stage's
        start, ``algorithm.transfer_actor_anchor``; not in the letter, docs/training.md): each
        actor step then minimises ``loss_actor / |loss_actor| + weight * mean(((a - a_0) /
        half)^2)``, the TorchRL actor loss scaled to magnitude 1 (as TD3+BC scales it) plus the
        squared distance of the action ``a`` from the anchor's ``a_0`` in half-ranges."""
        self.anchor = copy.deepcopy(self.actor).requires_grad_(False)
        self.anchor_weight = float(weight)
        if self._traced is not None:  # the update changed: trace it again
            self._traced = self._make_traced()

    def pull_to(self, law, weight: float, width: float) -> None:
        """Pull the actor toward a classical law far from the path (``algorithm.prior_pull``;
        not in the letter, docs/training.md): each actor step then minimises ``loss_actor /
        |loss_actor| + weight * mean(w ((a - law(X_PF)) / half)^2)``, with ``w = 1 - exp(-y_e^2
        / (2 width^2))``, the action's gap to the law in half-ranges, weighted by how far the
        observation is from the path. ``law`` is an ``agents.prior.ObservationLaw`` (it reads
        y_e by name). 10-15 m off the path the reward pays nothing at any heading, so there the
        critic's action gradient is noise and the law holds the approach; near the path (w -> 0)
        the critic alone shapes the actor, as TD3+BC's behaviour term would if weighted by
        state (Fujimoto and Gu 2021)."""
        self.pull = (law, float(weight), float(width))
        if self._traced is not None:  # the update changed: trace it again
            self._traced = self._make_traced()

    @property
    def policy(self) -> nn.Module:
        """The deterministic actor a stage evaluates and hands on: the Polyak average of the
        actor with ``algorithm.actor_average_rate`` (not in the letter; in the spirit of
        Nikishin et al. 2018, "Improving stability in deep RL with weight averaging"), else the
        actor itself. Exploration and the losses always use the actor."""
        return self.actor if self.average is None else self.average

    @torch.no_grad()
    def restart_average(self) -> None:
        """The average starts again at the actor as it is now (a transferred stage's start, or
        the actor cloned by the jump-start)."""
        if self.average is not None:
            torch._foreach_copy_(*self._average_pairs)

    @torch.no_grad()
    def hand_on_average(self) -> None:
        """The actor and the target actor take the average's weights (a stage's end: the next
        stage and the exported actor continue from the average; the critics stay)."""
        if self.average is None:
            return
        average, actor_params = self._average_pairs
        torch._foreach_copy_(actor_params, average)
        actor = self.loss.actor_network_params.flatten_keys()
        target = self.loss.target_actor_network_params.flatten_keys()
        for k in actor.keys():
            target[k].copy_(actor[k])

    @torch.no_grad()
    def _step_average(self) -> None:
        """a_bar <- a_bar + rate (a - a_bar), once per actor step (TD3: every policy_delay updates)."""
        torch._foreach_lerp_(*self._average_pairs, float(self.cfg.actor_average_rate))

    def _make_traced(self) -> TracedInPlace:
        return TracedInPlace(
            self._update_step, self._update_state, "algorithm.compile", self.loss._erase_cache
        )

    def _optimisers_stepped(self) -> bool:
        """Both Adams hold a state for every trainable tensor (their groups also list the
        networks' buffers, which never get one)."""
        return all(
            opt.state.get(p)
            for opt in (self.opt_actor, self.opt_critic)
            for g in opt.param_groups
            for p in g["params"]
            if p.requires_grad
        )

    def set_actor_lr_scale(self, scale: float) -> None:
        """The actor's next steps at ``scale`` times ``algorithm.actor_lr`` (the stage loop's
        linear decay, ``algorithm.actor_lr_decay``): each Adam step of the actor is cut to that
        fraction after it is taken, p <- p_0 + scale (p - p_0), which for the actor's Adam (no
        weight decay) is the step at lr = scale * actor_lr, its moments unchanged. Only with the option."""
        self._actor_lr_scale.fill_(scale)

    def _update_state(self) -> list[Tensor]:
        """Every tensor an update reads or writes besides the batch: the loss's parameters and
        buffers (the target networks among them), both optimisers' states, the anchor's and the
        actor's step factor."""
        state = [*self.loss.parameters(), *self.loss.buffers()]
        for opt in (self.opt_actor, self.opt_critic):
            for group in opt.param_groups:
                for p in group["params"]:
                    st = opt.state.get(p, {})  # (a read of opt.state[p] would create it)
                    state += [st[k] for k in sorted(st) if isinstance(st[k], Tensor)]
        if self.anchor is not None:
            state += [*self.anchor.parameters(), *self.anchor.buffers()]
        if self._actor_lr_scale is not None:
            state.append(self._actor_lr_scale)
        return [*state, self._half]

    def exploration_scale(self) -> float:
        s = getattr(self.noise, "sigma", None)
        if s is None:
            s = getattr(self.noise, "eps", torch.tensor(0.0))
        return float(s)

    def update(self, batch: TensorDict, actor: bool = True) -> dict[str, Tensor]:
        """One critic step and, every ``policy_delay`` calls, one actor step and a soft target
        update (with ``actor`` false: no actor step, and a target update every call, while the
        critic alone learns the value of the current actor). Returns ``loss_actor``,
        ``loss_critic`` and ``q_value`` (the predicted Q values). With ``algorithm.compile`` the
        whole of it (``_update_step``) is one compiled graph, traced on the first update after
        both optimisers have stepped (``compilation.TracedInPlace``)."""
        self.critic_steps += 1
        actor_step = actor and self.critic_steps % int(self.cfg.policy_delay) == 0
        if self.cfg.actor_spatial_penalty > 0:  # drawn here, so that a compiled update reads it
            obs = batch[self.actor.in_keys[0]]
            batch = batch.set(SPATIAL_NOISE, torch.randn_like(obs) * self._obs_noise)
        # traced once both optimisers hold their state (Adam creates it on its first step)
        if self._traced is not None and self._optimisers_stepped():
            loss_actor, loss_critic, q_value = self._traced(batch, actor_step)
        else:
            loss_actor, loss_critic, q_value = self._update_step(batch, actor_step)
        if not actor:  # the critic's target follows it (the target actor stays the actor)
            self.target.step()
        if actor_step and self.average is not None:
            self._step_average()
        return {"loss_actor": loss_actor, "loss_critic": loss_critic, "q_value": q_value}

    def _update_step(self, batch: TensorDict, actor_step: bool):
        """The update of ``update`` for a given ``actor_step``: (loss_actor, loss_critic,
        q_value). The TorchRL losses detach the critic in the actor loss and the actor in the
        critic loss, so one backward of their sum gives each network exactly its own gradient."""
        losses = self.loss(batch)
        loss_critic = losses[self.algorithm.critic_loss]
        self.opt_critic.zero_grad(set_to_none=True)
        self.opt_actor.zero_grad(set_to_none=True)
        loss_actor = losses["loss_actor"]
        if self.cfg.actor_rate_penalty > 0 and actor_step:
            loss_actor = loss_actor + self._rate_penalty(batch)
        behaviour = self._behaviour_terms(batch) if actor_step else []
        if behaviour:  # the actor loss scaled to magnitude 1 (as TD3+BC scales it), plus them
            scale = loss_actor.detach().abs().clamp_min(1e-6)
            loss_actor = loss_actor / scale + sum(behaviour)
        (loss_critic + loss_actor if actor_step else loss_critic).backward()
        self.opt_critic.step()
        if actor_step:
            if self._actor_lr_scale is None:
                self.opt_actor.step()
            else:  # the step at the decayed rate (set_actor_lr_scale)
                params = [
                    p for g in self.opt_actor.param_groups for p in g["params"] if p.requires_grad
                ]
                with torch.no_grad():
                    before = [p.clone() for p in params]
                self.opt_actor.step()
                with torch.no_grad():
                    for p, p_0 in zip(params, before, strict=True):
                        p.lerp_(p_0, 1 - self._actor_lr_scale)
            self.target.step()
        return losses["loss_actor"].detach(), loss_critic.detach(), losses["pred_value"].detach()

    def _behaviour_terms(self, batch: TensorDict) -> list[Tensor]:
        """The actor-loss terms that pull the action toward another policy's, each a mean
        squared gap in half-ranges: the anchor's (anchor_to), the law's far from the path
        (pull_to) and a nearby observation's (algorithm.actor_spatial_penalty); none when all
        are off."""
        terms = []
        obs = batch[self.actor.in_keys[0]]
        spatial = self.cfg.actor_spatial_penalty > 0
        if self.anchor is not None or self.pull is not None or spatial:
            a = self._act(obs)
        if spatial:  # CAPS's spatial term: the gap to the action of a nearby observation
            a_near = self._act(obs + batch[SPATIAL_NOISE])
            gap = (a - a_near) / self._half
            terms.append(self.cfg.actor_spatial_penalty * gap.pow(2).mean())
        if self.anchor is not None:
            a_0 = self.anchor(batch.select(*self.actor.in_keys).clone())["action"]
            terms.append(self.anchor_weight * ((a - a_0) / self._half).pow(2).mean())
        if self.pull is not None:
            law, weight, width = self.pull
            y_e = observed_errors(obs, law.names).y_e.unsqueeze(-1)
            w = 1 - torch.exp(-0.5 * (y_e / width) ** 2)
            gap = (a - law(obs).to(a.dtype)) / self._half
            terms.append(weight * (w * gap.pow(2)).mean())
        return terms

    def _rate_penalty(self, batch: TensorDict) -> Tensor:
        """c_a mean(|(pi(s') - pi(s)) / dt|^2) over the batch, s' the observation one control
        period after s (``algorithm.actor_rate_penalty``; not in the letter): the target
        reward's rate term -c r_d_dot^2 for the actor's own next command, differentiated through
        the actor. The critic cannot price that term, since X_PF does not carry the previous
        command; here the actor sees it directly, in the reward's units, added to the TorchRL
        actor loss (-Q). In the spirit of CAPS's temporal smoothness (Mysore et al. 2021).
        With ``algorithm.actor_rate_l1``, c_a mean(|pi(s') - pi(s)| / dt): the same gradient at
        every rate, so small slow changes of the command, which the square prices at almost
        nothing, pay as much per unit as the large ones (the command's total variation)."""
        obs = torch.cat((batch[self.actor.in_keys[0]], batch[NEXT_STEP_OBSERVATION]))
        now, later = self._act(obs).chunk(2)
        rate = (later - now) / self.control_period
        price = rate.abs() if self.cfg.actor_rate_l1 else rate.pow(2)
        return self.cfg.actor_rate_penalty * price.sum(-1).mean()

    def _act(self, obs: Tensor) -> Tensor:
        """The actor's action for a batch of observations, with the loss's own actor parameters:
        the ones its optimiser steps, and so the state that a compiled update reads and writes."""
        td = TensorDict({self.actor.in_keys[0]: obs}, batch_size=obs.shape[:1])
        with self.loss.actor_network_params.to_module(self.loss.actor_network):
            return self.loss.actor_network(td)["action"]

    def state_dict(self) -> dict:
        return {
            "loss": self.loss.state_dict(),
            "opt_actor": self.opt_actor.state_dict(),
            "opt_critic": self.opt_critic.state_dict(),
            "noise": self.noise.state_dict(),
            "critic_steps": self.critic_steps,
            **({} if self.average is None else {"average": self.average.state_dict()}),
        }

    def load_state_dict(self, sd: dict) -> None:
        self.loss.load_state_dict(sd["loss"])
        for opt, key in ((self.opt_actor, "opt_actor"), (self.opt_critic, "opt_critic")):
            kernel = {k: opt.defaults[k] for k in ("fused", "foreach")}
            opt.load_state_dict(sd[key])
            # the saved groups carry their run's kernel flags: keep this config's
            for group in opt.param_groups:
                group.update(kernel)
        if self._traced is not None:  # the optimisers' states are new tensors
            self._traced.refresh()
        self.noise.load_state_dict(sd["noise"])
        self.critic_steps = int(sd.get("critic_steps", 0))
        if self.average is not None:  # a state saved without an average starts one at its actor
            if "average" in sd:
                self.average.load_state_dict(sd["average"])
            else:
                self.restart_average()

"""Native TorchRL env of the USV fleet: ``FleetTask`` with E = num_envs as an ``EnvBase``.

Keys and shapes are exactly those ``PettingZooWrapper(usv_fleet_v0.parallel_env(...))``
produces (groups "leader" and "follower", see docs/envs.md):

    ("leader", "observation")      [E, 1, d]          ("follower", "observation")  [E, N, d or 2]
    (d = 6, X_PF; 7 with pf_integral)
    ("leader", "info", k)          [E, 1]             ("follower", "info", k)      [E, N]
    ("leader", "action")           [E, 1, 1]          ("follower", "action")       [E, N, 1]
    ("leader", "reward")           [E, 1, 1]          ("follower", "reward")       [E, N, 1]
    (group, "done" | "terminated" | "truncated")      [E, n, 1] bool
    "done" | "terminated" | "truncated"               [E, 1] bool (any agent, as the wrapper's
                                                      default done_on_any=True for parallel envs)

k in INFO_KEYS (y_e, alpha_e [deg], tau_u, tau_r, t, r_d), the parts of the group's reward and,
for a path-following group, their unit-weight basis (rewards.PF_REWARD_BASIS).
Everything lives on ``device``; partial resets follow the "_reset" mask (global [E, 1] or per
group [E, n, 1]: an env is reset if any entry is set).

``step_and_maybe_reset`` (the loop of TorchRL's collectors and of usv_marl's training) runs
a path of its own for this fixed key layout: the step, TorchRL's ``step_mdp`` and the partial
reset of the envs that are done, with the same keys and values as ``EnvBase``'s generic path
(tested entry by entry) and without its per-key bookkeeping. Inputs that path does not cover
(a preset "next", partial steps "_step", a lazily stacked or foreign-device tensordict, post-step
hooks) take the generic path.
"""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase, is_tensor_collection
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from usv_marl.config import check_device
from usv_marl.envs.fleet import F_OBS_HIGH, F_OBS_LOW, INFO_KEYS, FleetConfig, FleetTask

_INTEGER_DTYPES = (
    torch.bool,
    torch.uint8,
    torch.int8,
    torch.int16,
    torch.int32,
    torch.int64,
)  # converted to float


_DONE_KEYS = ("done", "terminated", "truncated")
# entries step_mdp does not carry from the root of a step's tensordict to the next one (the
# observations, info and dones come from "next" instead; actions and other entries stay)
_ROOT_DROP = frozenset(("next", "_reset", *_DONE_KEYS))
_GROUP_DROP = frozenset(("reward", "_reset", "observation", "info", *_DONE_KEYS))


class UsvFleetEnv(EnvBase):
    """Batched leader-follower USV env; ``overrides`` are ``FleetConfig`` fields."""

    _has_dynamic_specs = False

    def __init__(
        self,
        num_envs: int = 1,
        task: str = "path_following",
        num_followers: int = 2,
        device: torch.device | str = "cpu",
        seed: int | None = None,
        **overrides,
    ):
        cfg = FleetConfig.from_options(task=task, num_followers=num_followers, **overrides)
        check_device(device, "device")  # one line naming the key, not torch's traceback
        super().__init__(device=device, batch_size=torch.Size([int(num_envs)]))
        self.cfg = cfg
        self.task = FleetTask(self.cfg, num_envs=int(num_envs), device=self.device)
        self.num_envs = int(num_envs)
        self.groups = {"leader": 1} | (
            {"follower": self.cfg.num_followers} if self.cfg.num_followers else {}
        )
        self.group_map = {"leader": ["leader_0"]} | (
            {"follower": [f"follower_{i}" for i in range(self.cfg.num_followers)]}
            if self.cfg.num_followers
            else {}
        )
        self._make_specs()
        self._group_sizes = [1] + ([self.cfg.num_followers] if self.cfg.num_followers else [])
        self._group_bs = [(g, torch.Size([self.num_envs, n])) for g, n in self.groups.items()]
        self._group_info_keys = [self._info_keys(g) for g in self.groups]
        # checked in _step
        self._action_shapes = {g: self.full_action_spec[g, "action"].shape for g in self.groups}
        self._batch_size_E = torch.Size([self.num_envs])
        if seed is not None:
            self.set_seed(seed)

    # ------------------------------------------------------------------------ specs
    def _make_specs(self) -> None:
        E, dev = self.num_envs, self.device
        formation = self.cfg.task == "formation"
        (ll, lh), (fl, fh) = self.cfg.action_bounds
        obs, act, rew, done = {}, {}, {}, {}
        for g, n in self.groups.items():
            lo, hi = (
                (F_OBS_LOW, F_OBS_HIGH)
                if (formation and g == "follower")
                else self.task.pf_obs_bounds
            )
            d = len(lo)
            low = torch.tensor(lo, dtype=torch.float32, device=dev).expand(E, n, d).clone()
            high = torch.tensor(hi, dtype=torch.float32, device=dev).expand(E, n, d).clone()
            info = Composite(
                {k: Unbounded(shape=(E, n), device=dev) for k in self._info_keys(g)},
                shape=(E, n),
                device=dev,
            )
            obs[g] = Composite(
                observation=Bounded(
                    low=low, high=high, shape=(E, n, d), dtype=torch.float32, device=dev
                ),
                info=info,
                shape=(E, n),
                device=dev,
            )
            a_lo, a_hi = (ll, lh) if g == "leader" else (fl, fh)
            act[g] = Composite(
                action=Bounded(
                    low=a_lo, high=a_hi, shape=(E, n, 1), dtype=torch.float32, device=dev
                ),
                shape=(E, n),
                device=dev,
            )
            rew[g] = Composite(
                reward=Unbounded(shape=(E, n, 1), dtype=torch.float32, device=dev),
                shape=(E, n),
                device=dev,
            )
            done[g] = Composite(
                {
                    k: Categorical(n=2, shape=(E, n, 1), dtype=torch.bool, device=dev)
                    for k in ("done", "terminated", "truncated")
                },
                shape=(E, n),
                device=dev,
            )
        for k in ("done", "terminated", "truncated"):
            done[k] = Categorical(n=2, shape=(E, 1), dtype=torch.bool, device=dev)
        self.full_observation_spec = Composite(obs, shape=(E,), device=dev)
        self.full_action_spec = Composite(act, shape=(E,), device=dev)
        self.full_reward_spec = Composite(rew, shape=(E,), device=dev)
        self.full_done_spec = Composite(done, shape=(E,), device=dev)

    # ---------------------------------------------------------------------- helpers
    def _info_keys(self, g: str) -> tuple[str, ...]:
        """The info entries of group ``g``: INFO_KEYS, then the parts of its reward and, for a
        path-following group, their unit-weight basis (a formation follower has two parts; the
        columns of ``Out.reward_parts`` after them are unused)."""
        return INFO_KEYS + self.task.reward_part_names(g) + self.task.reward_basis_names(g)

    def _to_td(self, out, with_reward: bool) -> TensorDictBase:
        # Built with as few tensor ops as possible (split/unbind return all views in one call)
        # and TensorDict._new_unsafe: every value already has the spec's shape, dtype and
        # device, so the checks of TensorDict(...) would only cost time.
        dev = self.device
        new = TensorDict._new_unsafe
        obs = self.task.group_obs(out)
        f32 = torch.float32
        info = out.table
        info = info if info.dtype == f32 else info.float()
        term = out.terminated.unsqueeze(-1)
        trunc = out.truncated.unsqueeze(-1)
        done = term | trunc
        sizes = self._group_sizes
        parts = [
            info.split(sizes, 1),
            done.split(sizes, 1),
            term.split(sizes, 1),
            trunc.split(sizes, 1),
        ]
        if with_reward:
            rew = out.reward if out.reward.dtype == f32 else out.reward.float()
            parts.append(rew.unsqueeze(-1).split(sizes, 1))
        src, keys = {}, self._group_info_keys
        for j, (g, bs) in enumerate(self._group_bs):
            d = {
                "observation": obs[j],
                "info": new(
                    dict(zip(keys[j], parts[0][j].unbind(-1)[: len(keys[j])], strict=True)),
                    batch_size=bs,
                    device=dev,
                    nested=False,
                ),
                "done": parts[1][j],
                "terminated": parts[2][j],
                "truncated": parts[3][j],
            }
            if with_reward:
                d["reward"] = parts[4][j]
            src[g] = new(d, batch_size=bs, device=dev, nested=False)
        for j, k in enumerate(_DONE_KEYS):  # (E, 1) views of out.ended
            src[k] = out.ended[:, j : j + 1]
        return new(src, batch_size=self._batch_size_E, device=dev, nested=False)

    def _reset_mask(self, tensordict: TensorDictBase | None):
        if tensordict is None:
            return None
        masks = []
        r = tensordict.get("_reset", None)
        if r is not None:
            masks.append(r.reshape(self.num_envs, -1).any(-1))
        for g in self.groups:
            r = tensordict.get((g, "_reset"), None)
            if r is not None:
                masks.append(r.reshape(self.num_envs, -1).any(-1))
        if not masks:
            return None
        m = masks[0]
        for x in masks[1:]:
            m = m | x
        return m

    # ------------------------------------------------------------------------- API
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = self._reset_mask(tensordict)
        if self.task.scen is None:
            mask = None
        out = self.task.reset(mask)
        return self._to_td(out, with_reward=False)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        parts = []
        for (
            g,
            want,
            # shape and dtype of each group's action, before anything runs
        ) in self._action_shapes.items():
            a = tensordict.get((g, "action"), None)
            if not isinstance(a, torch.Tensor):
                raise ValueError(
                    f"({g!r}, 'action') is missing or not a tensor: expected shape {tuple(want)}"
                )
            if a.shape != want:
                raise ValueError(
                    f"({g!r}, 'action') must have shape {tuple(want)}, got {tuple(a.shape)}"
                )
            if a.is_complex() or not (a.is_floating_point() or a.dtype in _INTEGER_DTYPES):
                raise ValueError(f"({g!r}, 'action') must be a real tensor, got dtype {a.dtype}")
            parts.append(a)
        a = torch.cat(parts, dim=1).squeeze(-1)
        out = self.task.step(a)
        return self._to_td(out, with_reward=True)

    def _step_and_maybe_reset(self, tensordict: TensorDictBase):
        """``EnvBase``'s step, ``step_mdp`` and partial reset for this env's key layout (the
        module doc): the same keys and values, a fraction of the cost at a large batch."""
        if not self._fast_path_covers(tensordict):
            return super()._step_and_maybe_reset(tensordict)
        nxt = self._step(tensordict)
        tensordict._set_str("next", nxt, validated=True, inplace=False, non_blocking=False)
        root = self._next_root(tensordict, nxt)
        done = nxt._get_str("done", None).reshape(self.num_envs)
        if bool(done.any()):  # the one host sync, as in EnvBase.maybe_reset
            fresh = self._to_td(self.task.reset(done), with_reward=False)
            # FleetTask.reset returns every env's outputs (the stepped ones where not reset)
            for g, _ in self._group_bs:
                d = root._get_str(g, None)
                f = fresh._get_str(g, None)
                for k in ("observation", "info", *_DONE_KEYS):
                    d._set_str(k, f._get_str(k, None), validated=True, inplace=False)
            for k in _DONE_KEYS:
                root._set_str(k, fresh._get_str(k, None), validated=True, inplace=False)
            if not bool(done.all()):
                # EnvBase's partial reset pads the entries a reset does not return (the
                # actions, a policy's outputs) with zeros in the envs it resets
                keep = ~done
                returned = set(fresh.keys(include_nested=True, leaves_only=True))
                for key in list(root.keys(include_nested=True, leaves_only=True)):
                    v = root.get(key)
                    if key in returned or not isinstance(v, torch.Tensor):
                        continue
                    m = keep.reshape(-1, *([1] * (v.dim() - 1)))
                    root.set(key, torch.where(m, v, torch.zeros((), dtype=v.dtype)))
        return tensordict, root

    def _fast_path_covers(self, td: TensorDictBase) -> bool:
        return (
            type(td) is TensorDict
            and td.device == self.device
            and td.batch_size == self._batch_size_E
            and "next" not in td.keys()
            and "_step" not in td.keys()
            and self._post_step_mdp_hooks is None
            and not self.__dict__.get("_torchrl_native_autoreset", False)
        )

    def _next_root(self, td: TensorDictBase, nxt: TensorDictBase) -> TensorDictBase:
        """``step_mdp(td)`` as EnvBase runs it (actions kept): every entry of the root but
        "next", the rewards, the dones and "_reset", then the observations, info and dones of
        ``nxt``."""
        new, dev = TensorDict._new_unsafe, self.device
        src = {}
        for key, val in td.items():
            if key in _ROOT_DROP or key in self.groups:
                continue
            src[key] = val.copy() if is_tensor_collection(val) else val
        for g, bs in self._group_bs:
            n = nxt._get_str(g, None)
            old = td._get_str(g, None)
            d = {}
            if old is not None:
                for k, v in old.items():
                    if k not in _GROUP_DROP:
                        d[k] = v.copy() if is_tensor_collection(v) else v
            info = n._get_str("info", None)
            d["observation"] = n._get_str("observation", None)
            d["info"] = new(dict(info.items()), batch_size=bs, device=dev, nested=False)
            for k in _DONE_KEYS:
                d[k] = n._get_str(k, None)
            src[g] = new(d, batch_size=bs, device=dev, nested=False)
        for k in _DONE_KEYS:
            src[k] = nxt._get_str(k, None)
        return new(src, batch_size=self._batch_size_E, device=dev, nested=False)

    def _set_seed(self, seed: int | None):
        self.task.seed(seed)

    def remove_agent(self, agent: str, env_mask: torch.Tensor | None = None) -> None:
        """``agent`` leaves at the next step in every env (or where the (E,) mask is set):
        it is terminated then and stays done, with zero observation and reward, until reset."""
        self.task.request_leave(self.cfg.agent_index(agent), env_mask)

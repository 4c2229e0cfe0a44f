"""PettingZoo ParallelEnv of the USV fleet: ``FleetTask`` with one episode plus dicts.

    from usv_marl.envs import usv_fleet_v0
    env = usv_fleet_v0.parallel_env(task="formation", num_followers=2)
    obs, infos = env.reset(seed=0)
    obs, rew, term, trunc, infos = env.step({a: env.action_space(a).sample() for a in env.agents})

See docs/envs.md for spaces, bounds, termination and every config key.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from gymnasium import spaces
from pettingzoo import ParallelEnv

from usv_marl.envs.fleet import F_OBS_HIGH, F_OBS_LOW, INFO_KEYS, FleetConfig, FleetTask


def parallel_env(
    task: str = "path_following",
    num_followers: int = 2,
    render_mode: str | None = None,
    **overrides,
):
    """Build the env; ``overrides`` are ``FleetConfig`` fields (see docs/envs.md)."""
    return UsvFleetParallelEnv(
        task=task, num_followers=num_followers, render_mode=render_mode, **overrides
    )


def env(**kwargs):  # PettingZoo convention: AEC version
    from pettingzoo.utils.conversions import parallel_to_aec

    return parallel_to_aec(parallel_env(**kwargs))


class UsvFleetParallelEnv(ParallelEnv):
    metadata = {  # noqa: RUF012 (PettingZoo reads it from the class)
        "name": "usv_fleet_v0",
        "render_modes": ["rgb_array", "human"],
        "render_fps": 20,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        task: str = "path_following",
        num_followers: int = 2,
        render_mode: str | None = None,
        **overrides,
    ):
        if render_mode not in (None, "rgb_array", "human"):
            raise ValueError(
                f"unknown render_mode {render_mode!r} (known: None, 'rgb_array', 'human')"
            )
        self.cfg = FleetConfig.from_options(task=task, num_followers=num_followers, **overrides)
        self.render_mode = render_mode
        self.task = FleetTask(self.cfg, num_envs=1)
        self.possible_agents = self.cfg.agents
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        (ll, lh), (fl, fh) = self.cfg.action_bounds
        pf_lo, pf_hi = self.task.pf_obs_bounds
        pf_box = spaces.Box(
            np.array(pf_lo, np.float32), np.array(pf_hi, np.float32), dtype=np.float32
        )
        f_box = spaces.Box(
            np.array(F_OBS_LOW, np.float32), np.array(F_OBS_HIGH, np.float32), dtype=np.float32
        )
        formation = self.cfg.task == "formation"
        self.observation_spaces = {
            a: (f_box if (formation and a != "leader_0") else pf_box) for a in self.possible_agents
        }
        self.action_spaces = {
            a: spaces.Box(
                np.float32(ll if a == "leader_0" else fl),
                np.float32(lh if a == "leader_0" else fh),
                shape=(1,),
                dtype=np.float32,
            )
            for a in self.possible_agents
        }
        self._low = np.array([ll] + [fl] * self.cfg.num_followers, np.float64)
        self._high = np.array([lh] + [fh] * self.cfg.num_followers, np.float64)
        self._controlled = self.task.controlled.cpu().numpy()
        self._formation = formation
        self._np_dtype = np.float64 if self.task.dtype == torch.float64 else np.float32
        self._low_f, self._high_f = self._low.tolist(), self._high.tolist()
        self._controlled_f = self._controlled.tolist()
        # info of each agent: INFO_KEYS, the parts of its reward and, path following, their
        # unit-weight basis (FleetTask.reward_part_names, reward_basis_names)
        groups = ["leader" if a == "leader_0" else "follower" for a in self.possible_agents]
        self._part_names = [
            self.task.reward_part_names(g) + self.task.reward_basis_names(g) for g in groups
        ]
        self._info_keys = [(*INFO_KEYS, *n) for n in self._part_names]
        self.agents: list[str] = []
        self._renderer = None
        self._trail: list[np.ndarray] = []

    def observation_space(self, agent):
        return self.observation_spaces[self._check_agent(agent)]

    def action_space(self, agent):
        return self.action_spaces[self._check_agent(agent)]

    def _check_agent(self, agent: str) -> str:
        if agent not in self._index:
            raise ValueError(f"unknown agent {agent!r} (known: {', '.join(self.possible_agents)})")
        return agent

    # ------------------------------------------------------------------------- API
    def reset(self, seed: int | None = None, options: dict | None = None):
        out = self.task.reset(seed=seed)
        self.agents = list(self.possible_agents)
        self._trail = []
        obs, _, _, _, infos = self._convert(out, self.agents)
        if self.render_mode == "human":
            self.render()
        return obs, infos

    def remove_agent(self, agent: str) -> None:
        """``agent`` leaves: it is terminated at the next ``step`` and then gone."""
        self._check_agent(agent)
        if agent not in self.agents:
            raise ValueError(f"agent {agent!r} is not active (active: {', '.join(self.agents)})")
        self.task.request_leave(self._index[agent])

    def step(self, actions: dict):
        if not self.agents:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        index = self._index
        unknown = [a for a in actions if a not in index]
        if unknown:
            raise ValueError(
                f"unknown agent(s) {unknown} in actions (known: {', '.join(self.possible_agents)})"
            )
        # per-agent checks on Python floats: for a handful of agents much cheaper than numpy ufuncs
        a = [0.0] * len(self.possible_agents)
        clip = self.cfg.action_out_of_bounds == "clip"
        for name in self.agents:
            if name not in actions:
                raise ValueError(
                    f"missing action for agent {name!r} (active agents: {', '.join(self.agents)})"
                )
            v = actions[name]
            # the action space's own kind of sample (a float array of shape (1,)) needs no conversion
            if not (type(v) is np.ndarray and v.shape == (1,) and v.dtype.kind == "f"):
                v = _real_array(v, name)
                if v.size != 1 or v.ndim > 1:
                    raise ValueError(
                        f"action of {name!r} must have shape (1,), got shape {v.shape}"
                    )
                v = v.reshape(1)
            i = index[name]
            x, lo, hi = float(v[0]), self._low_f[i], self._high_f[i]
            if clip:
                # = np.clip(np.nan_to_num(x, nan=0), lo, hi), on Python floats
                x = 0.0 if math.isnan(x) else min(max(x, lo), hi)
            elif not self._controlled_f[i]:
                x = 0.0  # a scripted agent's action is not used
            elif not (lo <= x <= hi):  # also catches NaN and +-inf
                raise ValueError(
                    f"action of {name!r} is {np.float64(x)}, outside its space "
                    f"[{self._low[i]}, {self._high[i]}] (or not finite)"
                )
            a[i] = x
        act = torch.from_numpy(np.array(a, dtype=self._np_dtype).reshape(1, -1))
        if self.task.device.type != "cpu":
            act = act.to(self.task.device)
        out = self.task.step(act, checked=True)
        agents = self.agents
        obs, rew, term, trunc, infos = self._convert(out, agents)
        self.agents = [n for n in agents if not (term[n] or trunc[n])]
        if self.render_mode == "human":
            self.render()
        return obs, rew, term, trunc, infos

    def _convert(self, out, agents):
        # whole arrays to numpy or Python lists once (zero-copy on the CPU), then plain slicing
        obs_pf = out.obs_pf[0].numpy(force=True).astype(np.float32, copy=False)
        obs_f = (
            out.obs_f[0].numpy(force=True).astype(np.float32, copy=False)
            if self._formation
            else obs_pf
        )
        rew, term, trunc, table = (
            x[0].tolist() for x in (out.reward, out.terminated, out.truncated, out.table)
        )
        obs, r, te, tr, inf = {}, {}, {}, {}, {}
        index, keys = self._index, self._info_keys
        for name in agents:
            i = index[name]
            obs[name] = obs_f[i] if i else obs_pf[0]
            r[name] = rew[i]
            te[name] = term[i]
            tr[name] = trunc[i]
            k = keys[i]
            inf[name] = dict(zip(k, table[i][: len(k)]))  # INFO_KEYS, then its reward parts
        return obs, r, te, tr, inf

    # ----------------------------------------------------------------------- render
    def state(self) -> np.ndarray:
        """Global state: (1 + N, 6) array of [x, y, psi, u, v, r] of every vehicle."""
        return torch.stack(tuple(self.task.core.state), dim=-1)[0].cpu().numpy()

    def render(self):
        if self.render_mode is None:
            return None
        from usv_marl.envs.render import FleetRenderer

        if self._renderer is None:
            self._renderer = FleetRenderer(self.task, human=self.render_mode == "human")
        return self._renderer.draw(env_index=0)

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def _real_array(x, name: str) -> np.ndarray:
    """An agent's action as a float64 array, or a ValueError naming the agent (strings, None,
    complex numbers, objects)."""
    v = np.asarray(x)
    if v.dtype.kind not in "biuf":  # bool, int, unsigned, float
        raise ValueError(
            f"action of {name!r} must be a real number of shape (1,), got {type(x).__name__} {x!r:.60}"
        )
    return v.astype(np.float64)

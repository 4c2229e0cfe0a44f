"""The training distribution: the batched env of a stage (``cfg.env``) and draws of its episodes.

Training, the live evaluation, the validation of ``select: best`` and the studies in
``experiments/`` all take their episodes from here, so they see one distribution.
"""

from __future__ import annotations

from omegaconf import OmegaConf, open_dict
from tensordict import TensorDict

from usv_marl.rewards import SOURCE_REWARD


def pf_integral(cfg) -> bool:
    """Whether the path-following stages' X_PF carries y_int (env.pf_integral)."""
    return bool(cfg.env.pf_integral)


def with_stage(cfg, stage):
    """``cfg`` with the stage's own changes merged in: to the training distribution
    (``stage.env``, e.g. a random route) into ``cfg.env``, and to the algorithm
    (``stage.algorithm``, e.g. a transfer's learning rate) into ``cfg.algorithm``; ``cfg`` itself
    when the stage has none."""
    env, algorithm = stage.get("env") or {}, stage.get("algorithm") or {}
    if not env and not algorithm:
        return cfg
    out = cfg.copy()
    if env:
        out.env = merge_env(cfg.env, env)
    if algorithm:
        out.algorithm = OmegaConf.merge(cfg.algorithm, dict(algorithm))
    return out


def merge_env(env, changes):
    """The training distribution ``env`` with ``changes`` (a stage's env) put in its keys."""
    out = env.copy()
    with open_dict(out):  # a null node (random_route) takes a dict
        for k, v in OmegaConf.to_container(OmegaConf.create(dict(changes)), resolve=True).items():
            out[k] = v
    return out


def make_train_env(cfg, task: str, reward, seed: int, pf_heading=None, num_envs: int | None = None):
    """The batched env of a stage of ``task`` with ``reward`` (lambda_x, lambda_y, c, sigma_y), on
    the training distribution of ``cfg.env`` (with ``env.random_route``: a random waypoint route per
    episode, its legs switched at the acceptance circle of ``env.acceptance_radius``)."""
    from usv_marl.envs import UsvFleetEnv

    e = cfg.env
    route = e.get("random_route")
    routed = (
        {}
        if route is None
        else dict(
            random_route=OmegaConf.to_container(route, resolve=True),
            acceptance_radius=float(e.acceptance_radius),
        )
    )
    common = dict(
        num_envs=int(num_envs or cfg.budget.num_envs),
        device=cfg.device,
        seed=seed,
        max_steps=e.max_steps,
        path_start=(0.0, 0.0),
        path_end=(float(e.path_length), 0.0),
        lambda_x=reward.lambda_x,
        lambda_y=reward.lambda_y,
        c=reward.c,
        sigma_y=reward.sigma_y,
        sim=OmegaConf.to_object(cfg.sim),
        vessel=OmegaConf.to_object(cfg.vessel),
        controller=OmegaConf.to_object(cfg.controller),
        disturbance=bool(e.disturbance),
        uncertainty=bool(e.uncertainty),
        random_time_offset=tuple(e.random_time_offset),
        random_disturbance_scale=None
        if e.get("random_disturbance_scale") is None
        else tuple(e.random_disturbance_scale),
        **routed,
    )
    if task == "path_following":
        return UsvFleetEnv(
            task="path_following",
            num_followers=0,
            initial_y_e=0.0,
            random_speed=tuple(e.random_speed),
            random_y_e=tuple(e.random_y_e),
            random_psi_deg=tuple(e.random_psi_deg),
            random_path_angle_deg=tuple(e.random_path_angle_deg),
            random_path_length=None
            if e.random_path_length is None
            else tuple(e.random_path_length),
            random_start_delay=None
            if e.random_start_delay is None
            else tuple(e.random_start_delay),
            pf_integral=pf_integral(cfg),
            **common,
        )
    if task == "formation":
        return UsvFleetEnv(
            task="formation",
            num_followers=len(e.formation_followers),
            followers=[dict(f) for f in e.formation_followers],
            random_start_along=tuple(e.random_start_along),
            speed=float(e.formation_speed),
            heading_hold_speed=e.get("heading_hold_speed"),
            heading_policy=pf_heading,
            potential_field=bool(e.formation_potential),
            potential_damping=bool(e.formation_potential) and bool(e.formation_potential_damping),
            corridor=1e9,
            **common,
        )
    raise ValueError(f"unknown task {task!r}")


def zero_other_groups(env, td: TensorDict, g: str) -> None:
    """Zero actions for the groups a stage does not learn (the scripted formation leader)."""
    for other in env.groups:
        if other != g:
            td[other, "action"] = env.full_action_spec[other, "action"].zero()


def rollout_steps(env, actor, g: str, steps: int):
    """From a reset, ``steps`` steps of the batched ``env`` with ``actor`` acting for the group
    ``g`` (the other groups' actions zero): yields each step's TensorDict, its ``"next"``
    included. Finished episodes restart (``step_and_maybe_reset``); call it under no_grad."""
    td = env.reset()
    for _ in range(int(steps)):
        td[g] = actor(td[g].exclude("action"))
        zero_other_groups(env, td, g)
        td, td_next = env.step_and_maybe_reset(td)
        yield td
        td = td_next


def draw_pf_episodes(cfg, n: int, seed: int, path_length: float | None = None) -> dict:
    """``n`` path-following episodes of the training distribution (``cfg.env``), drawn by the
    training env's own reset with their own ``seed``: path ``start`` and ``end`` (n, 2), initial
    ``pose`` (x, y, psi) and ``speed`` u_d (n,), and ``time_offset``, the phase of omega(t) (n,);
    every vessel starts at rest. ``path_length`` (m) fixes the length instead of drawing it (a
    60 s run at 1.5 m/s passes the end of the shortest training path, 50 m)."""
    if int(n) < 1:
        raise ValueError(f"draw_pf_episodes: n must be >= 1 episode, got {n}")
    if path_length is not None:
        cfg = OmegaConf.merge(
            cfg, {"env": {"random_path_length": None, "path_length": float(path_length)}}
        )
    # the reward plays no part in the draws
    env = make_train_env(cfg, "path_following", SOURCE_REWARD, seed, num_envs=n)
    env.reset()
    return env.task.initial_conditions()

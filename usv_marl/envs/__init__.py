"""Environments: a PettingZoo ParallelEnv (``usv_fleet_v0``) and a native TorchRL env
(``UsvFleetEnv``), both thin adapters over the batched ``FleetTask`` (see docs/envs.md)."""

from usv_marl.envs import usv_fleet_v0
from usv_marl.envs.fleet import TASKS, FleetConfig, FleetTask, default_followers
from usv_marl.envs.render import save_gif


def __getattr__(name):  # torchrl is imported lazily: the PettingZoo env does not need it
    if name == "UsvFleetEnv":
        from usv_marl.envs.torchrl_env import UsvFleetEnv

        return UsvFleetEnv
    raise AttributeError(name)


__all__ = [
    "TASKS",
    "FleetConfig",
    "FleetTask",
    "UsvFleetEnv",
    "default_followers",
    "save_gif",
    "usv_fleet_v0",
]

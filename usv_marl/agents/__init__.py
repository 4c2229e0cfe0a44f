"""Learning agents (TorchRL modules and losses)."""

from usv_marl.agents.ddpg import DDPGAgent, make_actor, make_critic

__all__ = ["DDPGAgent", "make_actor", "make_critic"]

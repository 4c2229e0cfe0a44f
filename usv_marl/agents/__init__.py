"""Learning agents (TorchRL modules and losses)."""

from usv_marl.agents.actor_critic import ActorCriticAgent, make_actor, make_critic

__all__ = ["ActorCriticAgent", "make_actor", "make_critic"]

"""Learning agents (TorchRL modules and losses).

The names below load on first use: ``usv_marl.agents.checkpoint``, whose error type every
command line catches, then imports without TorchRL, and a bad setting fails in seconds."""

__all__ = ["ActorCriticAgent", "make_actor", "make_critic"]


def __getattr__(name: str):
    if name in __all__:
        from usv_marl.agents import actor_critic

        return getattr(actor_critic, name)
    raise AttributeError(f"module 'usv_marl.agents' has no attribute {name!r}")

"""autonav: neural architecture search for the visual encoder of navigation agents (Auto-Navigator)."""

__version__ = "0.1.0"


def _register_envs() -> None:
    """gymnasium 1.x has no plugin entry points any more, so ``import autonav`` registers the env ids itself;
    this is cheap, as ``autonav.envs`` loads no simulator code until an environment is built."""
    from autonav.envs import register_envs

    register_envs()


_register_envs()

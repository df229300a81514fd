"""uav_torchrl.

Importing the package registers the Gymnasium id ``uav_torchrl/UAVWorld-v0``
(:class:`uav_torchrl.envs.gym.UAVWorldGymEnv`); this only imports ``gymnasium`` (the env
itself, and torch, load lazily on ``gymnasium.make``).
"""

GYM_ENV_ID = "uav_torchrl/UAVWorld-v0"


def register_gym_env() -> None:
    """Register :data:`GYM_ENV_ID` with Gymnasium once (no-op if gymnasium is missing).

    ``max_episode_steps=None``: the world truncates itself at its ``max_steps`` ("lost"), so
    Gymnasium adds no ``TimeLimit`` of its own.
    """
    try:
        import gymnasium
    except ImportError:  # pragma: no cover - gymnasium is a dependency
        return
    if GYM_ENV_ID in gymnasium.registry:
        return
    gymnasium.register(
        id=GYM_ENV_ID,
        entry_point="uav_torchrl.envs.gym:UAVWorldGymEnv",
        max_episode_steps=None,
    )


register_gym_env()

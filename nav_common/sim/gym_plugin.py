"""Registers navfleet/PointNav-v0 with gymnasium, lazily: the entry point is a string, so nothing heavy is
imported until gymnasium.make() builds the env.

pyproject.toml declares `register_envs` as gymnasium's plugin entry point ([project.entry-points."gymnasium.envs"],
key = the namespace): gymnasium 0.26-0.29 call it on `import gymnasium` (gymnasium/envs/registration.py
load_plugin_envs in v0.29.1), so the plain id works after `pip install` with nothing else imported. gymnasium
1.0 removed that plugin system (its v1.0.0 release notes, "Removing The Plugin System"); there, name the module
in the id, gymnasium.make("nav_common.sim.gym_env:navfleet/PointNav-v0"), or import nav_common.sim.gym_env first.
"""
ENV_ID = "navfleet/PointNav-v0"
ENTRY_POINT = "nav_common.sim.gym_env:PointNavGymEnv"


def register_envs() -> None:
    """Idempotent: gymnasium's plugin loader, gym_env's import and a user may all call it."""
    # registration, not the gymnasium package: the 0.29 loader runs while gymnasium/__init__ is still importing.
    from gymnasium.envs.registration import register, registry

    if ENV_ID not in registry:
        register(id=ENV_ID, entry_point=ENTRY_POINT, max_episode_steps=None)

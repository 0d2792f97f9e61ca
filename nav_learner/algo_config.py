"""PPO's and BC's settings, without torch: command lines build --help from them at once (nav_learner.ppo and
nav_learner.bc use and re-export them). Defined in nav_common.run_config, the run's one config.
"""
from nav_common.run_config import BCConfig, PPOConfig

__all__ = ["BCConfig", "PPOConfig"]

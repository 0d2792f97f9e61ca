"""The one config of a training process (single-process trainer now, the distributed learner later).

Set it from flags and one file with nav_common.config (`--ppo.lr 1e-3`, `--config run.toml`); it is saved next
to every run (config.json) so a checkpoint always says how it was made. Defined in nav_common.run_config (the
run's one config, read by every process of a run); this module keeps the import path.
"""
from nav_common.run_config import EvalConfig, TrainConfig

__all__ = ["EvalConfig", "TrainConfig"]

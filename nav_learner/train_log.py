"""Training logs: the console / TensorBoard / W&B logger and the episode statistics of a rollout's ended episodes."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

from nav_common.config import to_dict
from nav_common.sim.metrics import summarize
from nav_learner.train_config import TrainConfig
from nav_common.wandb_log import WandbRun


class Logger:
    """A console line every `log_every` calls (rich), every scalar to tensorboard when cfg.log_dir is set and to
    Weights & Biases when cfg.wandb is (nav_common.wandb_log)."""

    # The console gets a readable subset; tensorboard gets everything.
    SHOWN = ("update", "epoch", "env_steps", "success", "spl", "episode_return", "loss", "accuracy", "entropy",
             "value_loss", "approx_kl", "explained_variance", "sps")

    def __init__(self, cfg: TrainConfig, total: int, what: str):
        self.cfg, self.console, self.writer, self.calls = cfg, Console(), None, 0
        self.progress, self.wandb = None, None
        if cfg.wandb:
            self.wandb = WandbRun(cfg.wandb, cfg.wandb_mode, to_dict(cfg), cfg.log_dir, job_type=what)
        if cfg.log_dir:
            from torch.utils.tensorboard import SummaryWriter

            Path(cfg.log_dir).mkdir(parents=True, exist_ok=True)
            (Path(cfg.log_dir) / "config.json").write_text(json.dumps(to_dict(cfg), indent=2))
            self.writer = SummaryWriter(cfg.log_dir)
            self.writer.add_text("config", "```\n" + json.dumps(to_dict(cfg), indent=2) + "\n```")
        if cfg.progress:
            self.progress = Progress("[bold]" + what, BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                                     console=self.console, transient=True)
            self.task = self.progress.add_task(what, total=total)
            self.progress.start()

    def log(self, step: int, metrics: dict, prefix: str = "train") -> None:
        self.calls += 1
        if self.writer is not None:
            for k, v in metrics.items():
                if isinstance(v, (int, float)) and np.isfinite(v):
                    self.writer.add_scalar(f"{prefix}/{k}", v, step)
        if self.wandb is not None:
            self.wandb.log(step, metrics, prefix)
        if self.progress is not None and prefix == "train":
            self.progress.advance(self.task)
        if prefix != "train" or self.calls % max(self.cfg.log_every, 1) == 0:
            keys = [k for k in self.SHOWN if k in metrics] if prefix == "train" else list(metrics)
            shown = " ".join(f"{k}={metrics[k]:.4g}" for k in keys if isinstance(metrics[k], (int, float)))
            self.console.log(f"{prefix}: {shown}", highlight=False, markup=False)

    def close(self) -> None:
        if self.progress is not None:
            self.progress.stop()
        if self.writer is not None:
            self.writer.close()
        if self.wandb is not None:
            self.wandb.close()


def episode_stats(ended: list[dict], returns: list[float]) -> dict:
    if not ended:
        return {"episodes": 0}
    s = summarize(ended)
    return {"episodes": len(ended), "success": s["success"], "spl": s["spl"], "episode_steps": s["steps"],
            "episode_return": float(np.mean(returns))}

"""The policy's settings (PolicyConfig) and their limits, without torch: command lines build --help from them
at once. nav_common.agent.policy builds the network from it (and re-exports it).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar, Literal

DEPTH_DTYPES = ("float32", "float16", "uint8")  # nav_common.agent.depth_codec: what the network sees of depth


def check_depth_dtype(name: str, where: str = "policy.") -> None:
    if name not in DEPTH_DTYPES:
        raise ValueError(f"{where}depth_dtype {name!r}: expected one of {', '.join(DEPTH_DTYPES)}")


MIN_HW, MAX_HW = 16, 256  # camera sizes every encoder is built and tested for (H and W independently)
RESNET50_MIN_HW = 64  # resnet50 downsamples by 64: below this its last stages only see padding


@dataclass
class PolicyConfig:
    depth: tuple[int, int] = (64, 64)  # (H, W) of the depth image, each in [16, 256]; follows the camera if not given
    rgb: bool = False  # also feed an RGB image of the same size
    encoder: Literal["cnn", "resnet", "resnet50"] = "cnn"  # cnn: 3-conv CPU default | resnet: small ResNet | resnet50: DD-PPO's
    hidden: int = 256  # RNN width; DD-PPO uses 512
    rnn: Literal["gru", "lstm"] = "gru"  # the recurrent core
    rnn_layers: int = 1  # DD-PPO uses a 2-layer LSTM
    num_actions: int = 4  # STOP, MOVE_FORWARD, TURN_LEFT, TURN_RIGHT
    critic: bool = True  # True for PPO, False for BC (BC's net == PPO's actor, same parameter names)
    visual_features: int = 256  # width of the encoder output; DD-PPO uses 512
    goal_features: int = 32  # width of the goal-vector embedding
    action_features: int = 32  # width of the previous-action embedding
    # What the network sees of depth and what a chunk carries: float32 | float16 | uint8
    # (nav_common.agent.depth_codec; uint8 cuts a 32x32 chunk's depth 4x). Part of the model's input, so
    # checkpoints record it.
    depth_dtype: str = "float32"

    # Named starting points, applied before the other settings (`--policy.preset paper --policy.hidden 256`).
    # "paper" is DD-PPO's PointNav net, habitat-lab habitat_baselines/config/pointnav/ddppo_pointnav.yaml:
    # backbone resnet50, rnn_type LSTM, num_recurrent_layers 2, hidden_size 512 (visual_fc -> hidden_size).
    PRESETS: ClassVar[dict[str, dict]] = {
        "cpu": {"encoder": "cnn", "hidden": 256, "rnn": "gru", "rnn_layers": 1, "visual_features": 256},
        "paper": {"encoder": "resnet50", "hidden": 512, "rnn": "lstm", "rnn_layers": 2, "visual_features": 512},
    }

    @classmethod
    def preset(cls, name: str, **overrides) -> "PolicyConfig":
        """PolicyConfig.preset("paper", depth=(256, 256)): the preset's values, then `overrides`."""
        if name not in cls.PRESETS:
            raise ValueError(f"unknown policy preset {name!r} (known: {', '.join(cls.PRESETS)})")
        return cls(**{**cls.PRESETS[name], **overrides})

    def check(self, where: str = "policy.") -> "PolicyConfig":
        """What no network can be built for, as one-line ValueErrors naming the settings."""
        h, w = (int(x) for x in self.depth)
        if not (MIN_HW <= h <= MAX_HW and MIN_HW <= w <= MAX_HW):
            raise ValueError(f"{where}depth {(h, w)}: height and width must each be in [{MIN_HW}, {MAX_HW}]")
        if self.encoder == "resnet50" and min(h, w) < RESNET50_MIN_HW:
            raise ValueError(f"{where}encoder=resnet50 (the paper preset) needs a camera of at least "
                             f"{RESNET50_MIN_HW}x{RESNET50_MIN_HW}, got {h}x{w}: use a larger camera or "
                             f"{where}encoder cnn / resnet")
        check_depth_dtype(self.depth_dtype, where)
        for name in ("hidden", "rnn_layers", "visual_features", "goal_features", "action_features", "num_actions"):
            if getattr(self, name) < 1:
                raise ValueError(f"{where}{name} must be >= 1, got {getattr(self, name)}")
        return self

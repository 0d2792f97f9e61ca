"""Rollout storage for T steps x N envs, and the acting loop that fills it.

The same two pieces serve the single-process trainer (local_trainer.py) and, later, the actor processes: an
actor fills a RolloutStorage exactly like the local trainer does and ships its arrays; the learner turns them
into a RolloutBatch. Buffers are numpy (what the wire encoder wants); `to_batch` wraps them as torch tensors
without copying.

Conventions (habitat's, see nav_learner/returns.py for the index convention of rewards / dones):
- masks[t] = 0 when obs_t is the first observation of an episode (the policy then zeroes the RNN state and
  feeds the "start" previous-action embedding); prev_actions[t] is stored as 0 there.
- dones[t] = the episode ended after step t (STOP, collision cap or time limit); truncated[t] = it was the
  time limit. For a truncated step, truncation_values[t] = V(final observation of the cut episode), computed
  with the hidden state the policy had after step t - the episode would have continued from exactly there.
- hidden = the RNN state BEFORE step 0 (the policy applies masks[0] to it itself).
"""
from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Callable

import numpy as np
import torch

from nav_common.agent.depth_codec import quantize_obs
from nav_common.agent.step_schema import STEP_FIELDS, STEP_NAMES, STEP_REQUIRED


@dataclass
class RolloutBatch:
    """One synchronous rollout, every tensor time-major [T, N, ...] (see nav_learner/returns.py for the index convention).
    The per-step fields are step_schema.STEP_FIELDS' `batch` names (checked below the class)."""
    obs: dict[str, torch.Tensor]  # "depth" [T,N,H,W,1], "pointgoal" [T,N,2], ("rgb" [T,N,H,W,3])
    prev_actions: torch.Tensor  # int64 [T,N], action taken at t-1 (ignored where masks == 0)
    masks: torch.Tensor  # float [T,N], 0 where obs_t starts an episode
    actions: torch.Tensor  # int64 [T,N]
    old_log_probs: torch.Tensor  # [T,N] log pi_k(a_t | h_t) from the actor
    old_values: torch.Tensor  # [T,N] V_k(h_t) from the actor
    rewards: torch.Tensor  # [T,N]
    dones: torch.Tensor  # bool [T,N], episode ended after step t
    truncated: torch.Tensor  # bool [T,N], ... and the end was a time-limit cut, not a true terminal
    bootstrap_value: torch.Tensor  # [N], V(obs after the env's last valid step)
    hidden: torch.Tensor  # [L,N,H], RNN state before step 0 (masks[0] is applied to it by the policy)
    valid: torch.Tensor | None = None  # bool [T,N], False on padding; None = all valid
    truncation_values: torch.Tensor | None = None  # [T,N], V(final obs) where truncated; None -> bootstrap 0

    @property
    def num_steps(self) -> int:
        return self.actions.shape[0]

    @property
    def num_envs(self) -> int:
        return self.actions.shape[1]

    def select_envs(self, idx: torch.Tensor) -> "RolloutBatch":
        """The sub-batch of env columns `idx`, whole sequences (hidden is [L,N,H]: columns are dim 1)."""
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if v is None:
                out[f.name] = None
            elif f.name == "obs":
                out[f.name] = {k: x[:, idx] for k, x in v.items()}
            elif f.name == "bootstrap_value":
                out[f.name] = v[idx]
            else:  # [T,N,...] and hidden [L,N,H] both have envs on dim 1
                out[f.name] = v[:, idx]
        return RolloutBatch(**out)

    def to(self, device) -> "RolloutBatch":
        moved = {f.name: getattr(self, f.name) for f in fields(self)}
        for k, v in moved.items():
            if isinstance(v, torch.Tensor):
                moved[k] = v.to(device)
        moved["obs"] = {k: x.to(device) for k, x in self.obs.items()}
        return replace(self, **moved)

    def valid_mask(self) -> torch.Tensor:
        if self.valid is None:
            return torch.ones_like(self.actions, dtype=torch.bool)
        return self.valid.bool()


assert {f.batch for f in STEP_FIELDS} <= {f.name for f in fields(RolloutBatch)}, \
    "step_schema names a RolloutBatch field it lacks"


_INSERT = tuple((f.name, f.optional) for f in STEP_FIELDS)  # RolloutStorage.insert's, in its argument order


def _np(x) -> np.ndarray:
    return x.detach().cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


class RolloutStorage:
    def __init__(self, num_steps: int, num_envs: int, obs_spec: dict[str, tuple[tuple[int, ...], np.dtype]],
                 hidden_shape: tuple[int, int]):
        """obs_spec: {key: (per-env shape, dtype)}, e.g. {"depth": ((64, 64, 1), np.float32)};
        hidden_shape: (layers, hidden) of the packed RNN state."""
        T, N = num_steps, num_envs
        self.num_steps, self.num_envs = T, N
        self.obs = {k: np.zeros((T, N, *shape), dtype) for k, (shape, dtype) in obs_spec.items()}
        for f in STEP_FIELDS:  # self.prev_actions, self.masks, ... [T, N] (step_schema)
            setattr(self, f.name, np.zeros((T, N), f.dtype))
        self.hidden = np.zeros((hidden_shape[0], N, hidden_shape[1]), np.float32)
        self.step = 0

    @classmethod
    def like(cls, num_steps: int, obs: dict[str, np.ndarray], hidden: torch.Tensor) -> "RolloutStorage":
        """Storage shaped after one batched observation [N, ...] and a hidden state [L, N, H]."""
        spec = {k: (tuple(v.shape[1:]), np.asarray(v).dtype) for k, v in obs.items()}
        return cls(num_steps, hidden.shape[1], spec, (hidden.shape[0], hidden.shape[2]))

    def start(self, hidden) -> None:
        """Begin a new rollout from RNN state `hidden` [L, N, H] (the state before its first step)."""
        self.hidden[:] = _np(hidden)
        self.step = 0

    def insert(self, obs: dict, *step) -> None:
        """Step t = self.step for all N envs: what the agent saw (obs, prev_actions, masks), did and got - obs,
        then one [N] value per field of step_schema.STEP_FIELDS, in its order; the optional last ones may be left
        out or None (stored as 0)."""
        t = self.step
        if t >= self.num_steps:
            raise IndexError(f"RolloutStorage is full ({self.num_steps} steps): call start() for a new rollout")
        if not STEP_REQUIRED <= len(step) <= len(STEP_FIELDS):
            raise TypeError(f"RolloutStorage.insert takes obs and {STEP_REQUIRED} to {len(STEP_FIELDS)} step values "
                            f"({', '.join(STEP_NAMES)}), not {len(step)}")
        for k, buf in self.obs.items():
            buf[t] = _np(obs[k])
        bufs = self.__dict__  # looked up by name each step: a caller may have replaced a buffer
        for (name, optional), v in zip(_INSERT, step):
            bufs[name][t] = 0.0 if v is None and optional else _np(v)
        for name, _ in _INSERT[len(step):]:
            bufs[name][t] = 0.0
        self.step = t + 1

    def to_batch(self, bootstrap_value) -> RolloutBatch:
        """The filled steps (all T, or a shorter prefix after preemption) as a RolloutBatch sharing memory."""
        n = self.step
        if n == 0:
            raise ValueError("RolloutStorage.to_batch: no steps inserted")
        t = torch.from_numpy
        return RolloutBatch(
            obs={k: t(v[:n]) for k, v in self.obs.items()},
            **{f.batch: t(getattr(self, f.name)[:n]) for f in STEP_FIELDS},
            bootstrap_value=torch.as_tensor(_np(bootstrap_value), dtype=torch.float32).reshape(self.num_envs),
            hidden=t(self.hidden))


# ---- acting ------------------------------------------------------------------------------------------------------
def obs_to_torch(obs: dict[str, np.ndarray], device: torch.device | str | None = None) -> dict[str, torch.Tensor]:
    return {k: torch.from_numpy(np.ascontiguousarray(v)).to(device or "cpu") for k, v in obs.items()}


@dataclass
class ActorState:
    """What carries over from one rollout to the next for N envs: the observation the next action is taken on,
    with its previous action, mask and the RNN state before it."""
    obs: dict[str, np.ndarray]
    prev_actions: torch.Tensor  # int64 [N]
    masks: torch.Tensor  # float [N], 0 where obs starts an episode
    hidden: torch.Tensor  # [L, N, H]
    episode_returns: np.ndarray | None = None  # running sum of rewards per env (for logging)

    @classmethod
    def initial(cls, policy, obs: dict[str, np.ndarray]) -> "ActorState":
        obs = _wire_obs(policy, obs)
        n = next(iter(obs.values())).shape[0]
        return cls(obs, torch.zeros(n, dtype=torch.int64), torch.zeros(n), policy.initial_hidden(n),
                   np.zeros(n, np.float64))


def _wire_obs(policy, obs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The observation as the chunk will carry it (depth in the policy's depth_dtype): what is acted on, stored
    and sent are the same bytes (depth_codec)."""
    cfg = getattr(policy, "cfg", None)
    return quantize_obs(obs, getattr(cfg, "depth_dtype", "float32"))


@torch.no_grad()
def truncation_values(policy, final_obs: list[dict], envs: list[int], actions: torch.Tensor,
                      hidden: torch.Tensor) -> torch.Tensor:
    """V(final observation) for the envs cut by the time limit: one more policy step continuing the cut episode
    (previous action = its last action, mask 1, the hidden state after that action)."""
    dev = hidden.device
    idx = torch.as_tensor(envs, dtype=torch.long, device=dev)
    obs = {k: torch.from_numpy(np.stack([o[k] for o in final_obs]))[None].to(dev) for k in final_obs[0]}
    _, value, _ = policy(obs, actions[idx][None], torch.ones(1, len(envs), device=dev), hidden[:, idx])
    return value[0]


@torch.no_grad()
def collect_rollout(policy, env, storage: RolloutStorage, state: ActorState,
                    generator: torch.Generator | None = None, should_stop: Callable[[int], bool] | None = None):
    """Act `storage.num_steps` steps in the batched env with the current policy, filling `storage`.
    `should_stop(t)`, asked before every step t >= 1, ends the rollout early with t steps (straggler
    preemption in the actors); storage.step says how many were taken.
    Returns (new state, bootstrap_value [N], metrics of the episodes that ended, their returns)."""
    storage.start(state.hidden)
    dev = state.hidden.device  # the policy's (ActorState.initial); numpy stays on the CPU
    obs, prev_actions, masks, hidden = state.obs, state.prev_actions.to(dev), state.masks.to(dev), state.hidden
    returns_acc = state.episode_returns if state.episode_returns is not None else np.zeros(env.num_envs)
    ended, ended_returns = [], []
    for t in range(storage.num_steps):
        if should_stop is not None and t > 0 and should_stop(t):
            break
        actions, log_probs, values, new_hidden = policy.act(obs_to_torch(obs, dev), prev_actions, masks, hidden,
                                                            generator=generator)
        next_obs, rewards, terminated, truncated, infos = env.step(actions.cpu().numpy())
        tv = np.zeros(env.num_envs, np.float32)
        cut = [b for b in range(env.num_envs) if truncated[b] and "final_observation" in infos[b]]
        if cut:
            tv[cut] = truncation_values(policy, [infos[b]["final_observation"] for b in cut], cut, actions,
                                        new_hidden).cpu().numpy()
        next_obs = _wire_obs(policy, next_obs)
        done = terminated | truncated
        storage.insert(obs, prev_actions, masks, actions, log_probs, values, rewards, done, truncated, tv)
        returns_acc += rewards
        for b in np.flatnonzero(done):
            if "metrics" in infos[b]:
                ended.append(infos[b]["metrics"])
                ended_returns.append(float(returns_acc[b]))
            returns_acc[b] = 0.0
        done_t = torch.from_numpy(done).to(dev)
        masks = (~done_t).float()
        prev_actions = torch.where(done_t, torch.zeros_like(actions), actions)  # habitat: 0 at episode starts
        obs, hidden = next_obs, new_hidden
    # V(obs after the last step), from the state the next rollout will start in.
    _, _, bootstrap, _ = policy.act(obs_to_torch(obs, dev), prev_actions, masks, hidden, deterministic=True)
    return ActorState(obs, prev_actions, masks, hidden, returns_acc), bootstrap, ended, ended_returns

"""The per-step rollout fields, defined once: what RolloutStorage allocates and fills, what a chunk carries
(nav_common.transport.messages: chunk_specs, storage_arrays) and what becomes of it in a RolloutBatch
(RolloutStorage.to_batch, nav_learner.gather.assemble).

Every field is one value per step and env: [T, N] in storage and in the batch, ("T", "B") on the wire (T' <= T
filled steps after preemption, B = the chunk's envs). The storage attribute and the wire key are `name`; the
RolloutBatch attribute is `batch` (the actor's log-probs and values are the learner's OLD ones). The order is the
wire order and the order RolloutStorage.insert takes them in. Pure (no torch, no numpy): the lowest layer that
storage (nav_common.agent), the wire (nav_common.transport) and the learner all import.

Semantics (habitat's conventions, see rollout.py and nav_learner/returns.py):
    prev_actions  the action taken at t-1, 0 where masks[t] == 0
    masks         0 where obs_t is the first observation of an episode, else 1
    actions       a_t
    log_probs     log pi_k(a_t | h_t) of the actor's policy k
    values        V_k(h_t) of the actor's policy k
    rewards       r_t
    dones         the episode ended after step t (STOP, collision cap or time limit)
    truncated     ... and the end was the time limit, not a true terminal
    truncation_values  V(final observation of the cut episode) where truncated, else 0
"""
from __future__ import annotations

from dataclasses import dataclass

# Plausible magnitude of a float on the wire: finite but absurd values (1e38 rewards, -1e30 log-probs) would
# overflow the PPO ratio exp(new - old) or the value loss; real ones are far inside.
BIG = 1e6


@dataclass(frozen=True)
class StepField:
    name: str  # RolloutStorage attribute and chunk array key
    dtype: str  # wire dtype string (nav_common.transport.wire.DTYPES); storage allocates np.dtype(dtype)
    batch: str  # RolloutBatch attribute
    bound: tuple[float, float] | None = None  # floats: plausible range, checked on receipt (lo <= x <= hi)
    action: bool = False  # int64 action index: checked on receipt to lie in [0, num_actions)
    optional: bool = False  # RolloutStorage.insert may leave it out (or pass None): stored as 0


STEP_FIELDS: tuple[StepField, ...] = (
    StepField("prev_actions", "<i8", "prev_actions", action=True),
    StepField("masks", "<f4", "masks", bound=(0.0, 1.0)),
    StepField("actions", "<i8", "actions", action=True),
    StepField("log_probs", "<f4", "old_log_probs", bound=(-1e4, 0.0)),
    StepField("values", "<f4", "old_values", bound=(-BIG, BIG)),
    StepField("rewards", "<f4", "rewards", bound=(-BIG, BIG)),
    StepField("dones", "|b1", "dones"),
    StepField("truncated", "|b1", "truncated"),
    StepField("truncation_values", "<f4", "truncation_values", bound=(-BIG, BIG), optional=True),
)
STEP_NAMES: tuple[str, ...] = tuple(f.name for f in STEP_FIELDS)
STEP_DIMS = ("T", "B")  # the wire's named dims of every step field

STEP_REQUIRED = sum(not f.optional for f in STEP_FIELDS)  # RolloutStorage.insert binds by position:
assert all(f.optional for f in STEP_FIELDS[STEP_REQUIRED:]), "the optional step fields come last"

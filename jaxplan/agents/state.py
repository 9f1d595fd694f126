"""What one training phase carries from update to update, and the phase's settings.

:class:`Runner` is the pytree the jitted updates advance; :class:`PhaseSpec` the static numbers
that every update rule reads, taken once from the validated config (:meth:`PhaseSpec.of`).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import ml_collections
from flax import struct

from jaxplan import runtime
from jaxplan.agents.rollout import PHASE_HEADS, PHASES, RolloutCarry
from jaxplan.sim.types import EnvParams


@struct.dataclass
class Runner:
    """Everything one phase of training carries from update to update (a pytree)."""

    states: dict  # TrainState of each network trained in this phase, by name ("lk_actor", ...)
    frozen: dict  # params of the networks not trained in this phase
    carry: RolloutCarry  # (B,) scenarios, observations, PRNG key, running episode statistics
    env_params: EnvParams  # (B,) per-scenario params (style weights differ)
    update: jax.Array  # int32 updates done in this phase

    @property
    def params(self) -> dict:
        """All four networks' params (trained and frozen)."""
        return dict(self.frozen, **{k: s.params for k, s in self.states.items()})


@dataclasses.dataclass(frozen=True)
class PhaseSpec:
    """The static settings of one training phase (sizes, schedules, the update rule's knobs)."""

    phase: str  # one of PHASES
    heads: tuple[str, ...]  # the heads this phase trains
    algo: str  # "a2c" (Algorithm 1) or "ppo"
    branch: bool  # the lane-change head fitted by the branch estimator
    num_envs: int  # B, scenarios
    num_steps: int  # N_d, decisions per rollout
    num_updates: int  # updates of the phase
    chunk: int  # updates per jitted chunk
    epochs: int  # passes over each update's data
    minibatches: int  # minibatches per pass
    gammas: dict  # discount by head
    gae_lambda: float  # GAE lambda (ppo)
    clip_eps: float  # PPO clip range
    normalize_advantages: bool
    entropy_coef: float  # entropy bonus at the phase's start ...
    entropy_coef_end: float  # ... annealed linearly to this at its end
    lc_temperature: float  # branch: the policy's target is softmax(Q / this)
    lc_branch_policy: str  # branch: the lane-change policy after the first decision

    @classmethod
    def of(cls, config: ml_collections.ConfigDict, phase: str) -> PhaseSpec:
        """The settings of ``phase`` from a validated config."""
        if phase not in PHASES:
            raise ValueError(f"phase={phase!r} is invalid: must be one of {PHASES}")
        tc = config.train
        heads = PHASE_HEADS[phase]
        branch = tc.lc_estimator == "branch" and phase == "lane_change"
        total = tc.total_env_steps
        if phase == "lane_change" and tc.lc_env_steps > 0:
            total = tc.lc_env_steps  # the lane-change phase's own length
        num_updates = max(total // (tc.num_envs * tc.num_steps), 1)
        # The branch estimator fits its targets with num_epochs x num_minibatches Adam steps
        # per update with either algo (one step per update fits a classifier too slowly).
        sgd = branch or tc.algo == "ppo"
        return cls(
            phase=phase,
            heads=heads,
            algo=tc.algo,
            branch=branch,
            num_envs=tc.num_envs,
            num_steps=tc.num_steps,
            num_updates=num_updates,
            chunk=min(tc.updates_per_chunk, num_updates),
            epochs=tc.num_epochs if sgd else 1,
            minibatches=tc.num_minibatches if sgd else 1,
            gammas={h: head_gamma(tc, h) for h in heads},
            gae_lambda=tc.gae_lambda,
            clip_eps=tc.clip_eps,
            normalize_advantages=tc.normalize_advantages,
            entropy_coef=tc.entropy_coef,
            entropy_coef_end=tc.entropy_coef_end,
            lc_temperature=tc.lc_temperature,
            lc_branch_policy=tc.lc_branch_policy,
        )

    @property
    def num_chunks(self) -> int:
        return -(-self.num_updates // self.chunk)

    @property
    def steps_per_update(self) -> int:
        """Decisions the policy drives per update (the branch estimator simulates C_p times as
        many: every path candidate's copy)."""
        return self.num_envs * self.num_steps

    def ent_coef(self, update: jax.Array) -> jax.Array:
        """The entropy bonus at ``update``: linear from ``entropy_coef`` to ``entropy_coef_end``."""
        frac = jnp.minimum(update.astype(jnp.float32) / max(self.num_updates - 1, 1), 1.0)
        return self.entropy_coef + (self.entropy_coef_end - self.entropy_coef) * frac


def head_gamma(tc: ml_collections.ConfigDict, head: str) -> float:
    """The discount of a head's returns: ``train.lc_gamma`` for the lane-change head where it is
    set (>= 0), else ``train.gamma`` (the lane-keep head always; Table 1's one discount)."""
    return float(tc.lc_gamma) if head == "lc" and tc.lc_gamma >= 0 else float(tc.gamma)


def shard_runner(runner: Runner, mesh) -> Runner:
    """Places batch-leading leaves sharded over the mesh and everything else replicated."""
    if mesh is None:
        return runner
    batch, repl = runtime.batch_sharding(mesh), runtime.replicated(mesh)
    b = runner.carry.ep_len.shape[0]

    def put(x):
        x = jnp.asarray(x)
        return runtime.place(x, batch if (x.ndim >= 1 and x.shape[0] == b) else repl)

    on_all = lambda tree: jax.tree.map(lambda x: runtime.place(x, repl), tree)  # noqa: E731
    return runner.replace(
        carry=jax.tree.map(put, runner.carry).replace(key=runtime.place(runner.carry.key, repl)),
        env_params=jax.tree.map(put, runner.env_params),
        states=on_all(runner.states),
        frozen=on_all(runner.frozen),
        update=runtime.place(runner.update, repl),
    )


__all__ = ["PhaseSpec", "Runner", "head_gamma", "shard_runner"]

"""Input validation of the simulator: once on the host, or on request inside jitted code.

Training never pays for checks: the jitted step has none. Inputs that a user builds by hand
(params, initial states, actions) are checked once at the boundary with :func:`check_params`,
:func:`check_state` and :func:`check_action`, each raising a one-line ``ValueError`` that names
the field, its value and what is allowed. Inside jitted code a caller can ask for the same
checks with ``TrafficEnv.checked_step`` (``jax.experimental.checkify``: ``err.throw()`` raises),
and every step reports ``info["invalid_state"]`` and ``info["invalid_action"]`` as flags.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from jaxplan import params as table
from jaxplan.sim.types import EnvParams

__all__ = [
    "MAX_YAW",
    "PARAM_RULES",
    "STATE_RULES",
    "check_action",
    "check_params",
    "check_state",
    "checked_state",
    "state_flag",
]

MAX_YAW = 1.2  # largest |yaw| relative to the road a state may have (tan(yaw) ~ 2.6) [rad]

# field -> (rule on the float value, what is allowed), from the table of jaxplan.params (the
# only place the rules are written; the config's rules for the same fields come from it too).
PARAM_RULES: dict[str, tuple[Callable[[float], bool], str]] = {
    p.name: (p.rule.ok, p.rule.text()) for p in table.TABLE
}


def check_params(params: EnvParams) -> EnvParams:
    """Checks every field of ``params`` (any batch shape); returns ``params``.

    Each field against its rule in :data:`PARAM_RULES`, and each ``(lower, upper)`` pair of
    :data:`jaxplan.params.ORDERED` (``v_des_lo <= v_des_hi``, ...) element by element.

    Raises:
        ValueError: ``EnvParams.FIELD=VALUE is invalid: must be ...`` for the first bad field
            (the first bad element of a batched field).
    """
    values = {}
    for f in dataclasses.fields(params):
        value = np.asarray(jax.device_get(getattr(params, f.name)), np.float64)
        rule, allowed = PARAM_RULES.get(f.name, (math.isfinite, "a finite number"))
        for x in value.reshape(-1):
            if not math.isfinite(x) or not rule(float(x)):
                where = "" if value.ndim == 0 else f" (an element of a {value.shape} array)"
                raise ValueError(
                    f"EnvParams.{f.name}={float(x)!r}{where} is invalid: must be {allowed}"
                )
        values[f.name] = value
    for lo, hi in table.ORDERED:
        a, b = np.broadcast_arrays(values[lo], values[hi])
        if (a > b).any():
            k = np.argmax((a > b).reshape(-1))
            x, y = float(a.reshape(-1)[k]), float(b.reshape(-1)[k])
            raise ValueError(f"EnvParams.{lo}={x!r} is invalid: must be <= {hi}={y!r}")
    ring, lanes, cars, length, gap = np.broadcast_arrays(*(values[f] for f in table.FIT_FIELDS))
    need = table.ring_needed(lanes, cars, length, gap)
    short = ring < need
    if short.any():
        k = int(np.argmax(short.reshape(-1)))
        ring, lanes, cars, length, gap, need = (
            float(x.reshape(-1)[k]) for x in (ring, lanes, cars, length, gap, need)
        )
        raise ValueError(
            f"EnvParams.ring_length={ring!r} is invalid: {cars:g} cars and the ego "
            f"({length:g} m long, idm_s0 = {gap:g} m apart) do not fit on {lanes:g} lanes: "
            f"must be >= {need:.4g} m"
        )
    return params


# The state's rules, one list for both checks (check_state on the host, checked_state inside
# jitted code), so that they cannot disagree: (field, rule on its float32 values with the array
# module xp, what is allowed). Every rule also requires the values to be finite. The bounds are
# compared in float32, as the state holds them: yaw = 1.2 (float32: 1.2000000477) is at the
# bound for both, where the host once compared in float64 and refused it.
_YAW32 = np.float32(MAX_YAW)
STATE_RULES: tuple[tuple[str, Callable, str], ...] = (
    ("ego.s", lambda x, xp: True, "finite"),
    ("ego.l", lambda x, xp: True, "finite"),
    ("ego.v", lambda x, xp: x >= 0, "a finite speed >= 0 m/s"),
    (
        "ego.yaw",
        lambda x, xp: xp.abs(x) <= _YAW32,
        f"finite, |yaw| <= {MAX_YAW} rad (the candidates' path slope is tan(yaw))",
    ),
    ("ego.a_tau", lambda x, xp: True, "finite"),
    ("ego.a_n", lambda x, xp: True, "finite"),
    ("others.s", lambda x, xp: True, "finite"),
    ("others.l", lambda x, xp: True, "finite"),
    ("others.v", lambda x, xp: x >= 0, "finite speeds >= 0 m/s"),
    ("others.yaw", lambda x, xp: True, "finite"),
)
_WALKER = "for a free walker with a lateral speed: must lie within its turn-around points"


def _field(state, name: str):
    part, leaf = name.split(".")
    return getattr(getattr(state, part), leaf)


def _walker_outside(peds, xp):
    """(l, l_lo, l_hi, outside) flat: free walkers with a lateral speed outside [l_lo, l_hi].

    A free walker crossing the road bounces between l_lo and l_hi only from inside them
    (traffic.pedestrians_step); the prediction of it (traffic.walker_lateral_at) assumes so."""
    l, lo, hi = (xp.asarray(x, xp.float32).reshape(-1) for x in (peds.l, peds.l_lo, peds.l_hi))
    across = (
        xp.asarray(peds.active).reshape(-1)
        & ~xp.asarray(peds.crossing).reshape(-1)
        & (xp.asarray(peds.vl).reshape(-1) != 0.0)
    )
    return l, lo, hi, across & ~((lo <= l) & (l <= hi))


def check_state(state, params: EnvParams):
    """Checks an (unbatched or batched) ``EnvState`` that a user built; returns it.

    The rules of :data:`STATE_RULES` (the ego's speed finite and >= 0, its yaw within
    ``MAX_YAW`` of the road tangent, every position and acceleration finite; the others' speeds
    finite and >= 0, their positions and headings finite) and a free walker with a lateral
    speed between its turn-around points. :func:`checked_state` makes the same checks inside
    jitted code (``TrafficEnv.checked_step``).

    Raises:
        ValueError: naming the field, its value and what is allowed.
    """
    state = jax.device_get(state)
    for name, ok, allowed in STATE_RULES:
        x = np.asarray(_field(state, name), np.float32).reshape(-1)
        with np.errstate(invalid="ignore"):
            wrong = ~np.isfinite(x) | ~np.asarray(ok(x, np), bool)
        if wrong.any():
            raise ValueError(f"{name}={float(x[np.argmax(wrong)])!r} is invalid: must be {allowed}")
    l, lo, hi, outside = _walker_outside(state.peds, np)
    if outside.any():
        k = int(np.argmax(outside))
        raise ValueError(
            f"peds.l={float(l[k])!r} is invalid {_WALKER} [l_lo, l_hi] = [{float(lo[k])!r}, "
            f"{float(hi[k])!r}]"
        )
    return state


def checked_state(state) -> None:
    """:func:`check_state`'s rules as ``checkify.check``\\ s, for jitted code (one per rule).

    Call it inside a function that ``jax.experimental.checkify.checkify`` wraps; a failed rule
    names the field, its first bad value and what is allowed, as :func:`check_state` does.
    """
    from jax.experimental import checkify

    for name, ok, allowed in STATE_RULES:
        x = jnp.asarray(_field(state, name), jnp.float32).reshape(-1)
        wrong = ~jnp.isfinite(x) | ~jnp.asarray(ok(x, jnp), bool)
        checkify.check(
            ~jnp.any(wrong),
            f"{name}={{x}} is invalid: must be {allowed}",
            x=x[jnp.argmax(wrong)] if x.size else jnp.float32(0.0),
        )
    l, lo, hi, outside = _walker_outside(state.peds, jnp)
    k = jnp.argmax(outside)
    checkify.check(
        ~jnp.any(outside),
        f"peds.l={{l}} is invalid {_WALKER} [l_lo, l_hi] = [{{lo}}, {{hi}}]",
        l=l[k],
        lo=lo[k],
        hi=hi[k],
    )


def check_action(action, num_actions: tuple[int, int]) -> np.ndarray:
    """A host-side action ``(i, j)`` as int32, or a one-line ``ValueError``.

    Args:
        action: array-like of shape ``(2,)`` (or ``(..., 2)``) of integers.
        num_actions: ``(C_p, C_s)`` of the environment.
    """
    a = np.asarray(action)
    cp, cs = num_actions
    if a.shape[-1:] != (2,):
        raise ValueError(
            f"action={action!r} is invalid: must have shape (..., 2): (path i, speed j)"
        )
    if not np.issubdtype(a.dtype, np.integer):
        if not (np.all(np.isfinite(a)) and np.all(np.mod(a, 1) == 0)):
            raise ValueError(f"action={action!r} is invalid: must be integers (path i, speed j)")
    a = a.astype(np.int64)
    if (
        (a[..., 0] < 0).any()
        or (a[..., 0] >= cp).any()
        or (a[..., 1] < 0).any()
        or (a[..., 1] >= cs).any()
    ):
        raise ValueError(
            f"action={action!r} is invalid: path i must be in [0, {cp}) and speed j in [0, {cs})"
        )
    return a.astype(np.int32)


def state_flag(ego) -> jax.Array:
    """In-jit validity of the ego's state: finite, speed >= 0, |yaw| <= MAX_YAW (bool)."""
    fields = (ego.s, ego.l, ego.v, ego.yaw)
    finite = jnp.all(jnp.stack([jnp.isfinite(x) for x in fields]))
    return finite & (ego.v >= 0.0) & (jnp.abs(ego.yaw) <= MAX_YAW)

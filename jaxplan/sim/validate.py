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
    return params


def check_state(state, params: EnvParams):
    """Checks an (unbatched or batched) ``EnvState`` that a user built; returns it.

    The ego's speed finite and >= 0, its yaw within ``MAX_YAW`` of the road tangent, every
    position finite; the others' speeds finite and >= 0; a free walker with a lateral speed
    between its turn-around points.

    Raises:
        ValueError: naming the field, its value and what is allowed.
    """
    ego = jax.device_get(state.ego)
    others = jax.device_get(state.others)

    def bad(name, x, ok, allowed):
        x = np.asarray(x, np.float64).reshape(-1)
        wrong = ~np.isfinite(x) | ~ok(x)
        if wrong.any():
            raise ValueError(f"{name}={float(x[np.argmax(wrong)])!r} is invalid: must be {allowed}")

    finite = (lambda x: np.isfinite(x), "finite")  # noqa: E731 - a rule pair
    bad("ego.v", ego.v, lambda x: x >= 0, "a finite speed >= 0 m/s")
    bad(
        "ego.yaw",
        ego.yaw,
        lambda x: np.abs(x) <= MAX_YAW,
        f"finite, |yaw| <= {MAX_YAW} rad (the candidates' path slope is tan(yaw))",
    )
    for name in ("s", "l", "a_tau", "a_n"):
        bad(f"ego.{name}", getattr(ego, name), *finite)
    bad("others.v", others.v, lambda x: x >= 0, "finite speeds >= 0 m/s")
    for name in ("s", "l", "yaw"):
        bad(f"others.{name}", getattr(others, name), *finite)
    # A free walker crossing the road bounces between l_lo and l_hi only from inside them
    # (traffic.pedestrians_step); the prediction of it (traffic.walker_lateral_at) assumes so.
    peds = jax.device_get(state.peds)
    l, lo, hi = (np.asarray(x, np.float64).reshape(-1) for x in (peds.l, peds.l_lo, peds.l_hi))
    across = (
        np.asarray(peds.active).reshape(-1)
        & ~np.asarray(peds.crossing).reshape(-1)
        & (np.asarray(peds.vl).reshape(-1) != 0.0)
    )
    outside = across & ~((lo <= l) & (l <= hi))
    if outside.any():
        k = int(np.argmax(outside))
        raise ValueError(
            f"peds.l={float(l[k])!r} is invalid for a free walker with a lateral speed: must "
            f"lie within its turn-around points [l_lo, l_hi] = [{float(lo[k])!r}, "
            f"{float(hi[k])!r}]"
        )
    return state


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

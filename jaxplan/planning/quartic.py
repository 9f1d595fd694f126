"""Closed-form quartics of the path (eq. 4) and speed (eq. 7) candidates, in normalised variables.

Both candidate families are quartics with the same boundary structure: in a normalised variable
``u`` in [0, 1] (``sigma = (s - s_t) / S`` for the path, ``tau = t / T`` for the speed),

    q(u) = c0 + c1 u + c2 u^2 + c3 u^3 + c4 u^4,
    q(0) = c0,  q'(0) = c1,  q(1) = q_end,  q'(1) = d_end,  q''(1) = 0.

With ``A = q_end - c0 - c1`` and ``B = d_end - c1`` the three remaining conditions
``c2 + c3 + c4 = A``, ``2 c2 + 3 c3 + 4 c4 = B``, ``2 c2 + 6 c3 + 12 c4 = 0`` solve to

    c2 = 6 A - 3 B,   c3 = 5 B - 8 A,   c4 = 3 A - 2 B.

No linear solve (batched ``jnp.linalg.solve`` is slower and can deadlock on CPU), and in the
normalised variables every coefficient is of the size of the boundary values, which float32 needs:
in raw variables ``p4 = c4 / T^4`` spans ten orders of magnitude across the grid.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["coeffs", "end_coeffs", "evaluate"]


def end_coeffs(a: jax.Array, b: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(c2, c3, c4) of the normalised quartic from ``A`` and ``B`` (see module docstring)."""
    return 6.0 * a - 3.0 * b, 5.0 * b - 8.0 * a, 3.0 * a - 2.0 * b


def coeffs(
    q0: jax.Array, d0: jax.Array, q_end: jax.Array, d_end: jax.Array
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array, jax.Array]:
    """All five normalised coefficients ``(c0, c1, c2, c3, c4)``; arguments broadcast.

    Args:
        q0: value at u = 0.
        d0: derivative dq/du at u = 0.
        q_end: value at u = 1.
        d_end: derivative dq/du at u = 1 (the second derivative there is 0).
    """
    q0, d0, q_end, d_end = jnp.broadcast_arrays(q0, d0, q_end, d_end)
    c2, c3, c4 = end_coeffs(q_end - q0 - d0, d_end - d0)
    return q0, d0, c2, c3, c4


def evaluate(c: tuple[jax.Array, ...], u: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Value, first and second derivative (w.r.t. ``u``) of the normalised quartic at ``u``.

    ``c`` broadcasts against ``u`` (give it trailing singleton axes to evaluate on a grid).
    """
    c0, c1, c2, c3, c4 = c
    q = c0 + u * (c1 + u * (c2 + u * (c3 + u * c4)))
    dq = c1 + u * (2.0 * c2 + u * (3.0 * c3 + u * 4.0 * c4))
    ddq = 2.0 * c2 + u * (6.0 * c3 + u * 12.0 * c4)
    return q, dq, ddq

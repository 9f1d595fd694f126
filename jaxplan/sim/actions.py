"""The joint action index: one integer for the pair ``(i, j)`` of path and speed candidate.

``k = i * C_s_total + j`` with ``i`` in ``[0, C_p)`` and ``j`` in ``[0, C_s_total)`` (``C_s_total``
counts the emergency speed candidate at ``j = 0``), so ``k`` is in ``[0, C_p * C_s_total)`` and runs
over the speeds of path 0 first. For trainers that want one ``Discrete`` action; the environment
itself takes the pair. Works on Python ints, numpy and JAX arrays of any shape.
"""

from __future__ import annotations

__all__ = ["from_joint", "to_joint"]


def to_joint(i, j, num_speed_total: int):
    """The joint index ``k = i * num_speed_total + j`` of path ``i`` and speed ``j``."""
    return i * num_speed_total + j


def from_joint(k, num_speed_total: int):
    """The pair ``(i, j)`` of the joint index ``k`` (the inverse of :func:`to_joint`)."""
    return k // num_speed_total, k % num_speed_total

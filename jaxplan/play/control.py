"""The keys a person drives with, and the command they give the human car.

Arrow keys: up / down accelerate / brake *smoothly* (the commanded acceleration moves towards
``accel_max`` or ``-brake_max`` at ``jerk`` m/s^3 while the key is held, and back to 0, holding
the speed, at the same rate when neither is); left / right start a lane change (one lane per
press, the lane numbering of ``sim.types``: left is towards lane 0). ``p`` (or space) pauses,
``r`` restarts the episode, ``escape`` (or ``q``) quits.

Key sources give, per planning period, the set of key names held; a press is a key held now
and not one period before. :class:`ScriptedKeys` plays a list of such sets (tests, CI, the
shipped example drive); :class:`PygameKeys` reads the keyboard.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Sequence

KEYS = ("up", "down", "left", "right", "pause", "restart", "quit")


@dataclasses.dataclass
class Control:
    """The human car's command, updated once per planning period from the keys held.

    Attributes:
        accel: the commanded acceleration [m/s^2].
        target_lane: the lane steered to (int).
        accel_max: the largest acceleration [m/s^2]; brake_max: the hardest braking [m/s^2]
            (the play loop uses eq. 22's d_m, ``params.max_decel``, so that a cut-in that
            leaves the ego eq. 22's safe distance stays avoidable); jerk: the rate at which
            the command moves [m/s^3].
    """

    accel: float
    target_lane: int
    num_lanes: int
    accel_max: float = 3.0
    brake_max: float = 5.0
    jerk: float = 6.0

    def update(self, held: set[str], pressed: set[str], dt: float) -> None:
        """One planning period of ``dt`` seconds with keys ``held`` (``pressed``: new ones)."""
        if "up" in held and "down" not in held:
            goal = self.accel_max
        elif "down" in held and "up" not in held:
            goal = -self.brake_max
        else:
            goal = 0.0
        step = self.jerk * dt
        self.accel = min(max(goal, self.accel - step), self.accel + step)
        if "left" in pressed:
            self.target_lane = max(self.target_lane - 1, 0)
        if "right" in pressed:
            self.target_lane = min(self.target_lane + 1, self.num_lanes - 1)


class ScriptedKeys:
    """Keys from a list: ``frames[k]`` is the set held in planning period ``k`` (then none)."""

    def __init__(self, frames: Sequence[Iterable[str]]):
        self.frames = [set(f) for f in frames]
        bad = sorted({k for f in self.frames for k in f} - set(KEYS))
        if bad:
            raise ValueError(f"key {bad[0]!r} is invalid: must be one of {', '.join(KEYS)}")
        self.k = 0

    @classmethod
    def from_segments(cls, segments: Sequence[tuple[float, float, str]], dt: float, total: float):
        """``[(t_start, t_end, key), ...]`` [s]: ``key`` held over ``[t_start, t_end)``."""
        n = int(round(total / dt))
        frames = [set() for _ in range(n)]
        for t0, t1, key in segments:
            for k in range(int(round(t0 / dt)), min(int(round(t1 / dt)), n)):
                frames[k].add(key)
        return cls(frames)

    def poll(self) -> set[str]:
        """The keys held in the next planning period."""
        held = self.frames[self.k] if self.k < len(self.frames) else set()
        self.k += 1
        return set(held)

    @property
    def finished(self) -> bool:
        return self.k >= len(self.frames)


class PygameKeys:
    """The keyboard, through pygame's event queue and key state (needs ``pygame.init()``)."""

    def __init__(self):
        import pygame

        self.pg = pygame
        self.names = {
            pygame.K_UP: "up",
            pygame.K_DOWN: "down",
            pygame.K_LEFT: "left",
            pygame.K_RIGHT: "right",
            pygame.K_p: "pause",
            pygame.K_SPACE: "pause",
            pygame.K_r: "restart",
            pygame.K_ESCAPE: "quit",
            pygame.K_q: "quit",
        }
        self.finished = False

    def poll(self) -> set[str]:
        pg = self.pg
        held = set()
        for ev in pg.event.get():
            if ev.type == pg.QUIT:
                held.add("quit")
            elif ev.type == pg.KEYDOWN and ev.key in self.names:
                held.add(self.names[ev.key])  # a tap shorter than a period still counts
        state = pg.key.get_pressed()
        held |= {name for code, name in self.names.items() if state[code]}
        return held


def presses(held: set[str], before: set[str]) -> set[str]:
    """The keys pressed now: held now and not in the period before."""
    return held - before

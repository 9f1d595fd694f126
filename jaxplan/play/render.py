"""The picture of one planning period (a :class:`~jaxplan.play.session.View`), drawn with pygame.

The road view follows the ego: the camera sits on it and turns with the road's heading at its
station, so the road runs left to right near the ego on the S-road as on the straight ones;
stations are unwrapped about the ego (ring roads). Below the road a panel gives the ego's
speed and decision, the decision's reward terms and the human car's speed and command.
Drawn on any ``pygame.Surface``: the window's, or an off-screen one for tests and CI
(``SDL_VIDEODRIVER=dummy``).
"""

from __future__ import annotations

import numpy as np

from jaxplan.viz.figures import box_corners
from jaxplan.viz.traversal import global_pose as to_global

WIDTH, ROAD_H, PANEL_H = 960, 250, 120
HEIGHT = ROAD_H + PANEL_H
SCALE = 10.0  # [px/m]
EGO_X = 0.35  # the ego's place across the window (fraction of its width)
BEHIND, AHEAD = 40.0, 70.0  # road drawn from this far behind the ego to this far ahead [m]

GRASS = (92, 135, 80)
ROAD = (70, 70, 74)
LINE = (235, 235, 235)
EGO = (30, 110, 230)
HUMAN = (230, 150, 20)
OTHER = (200, 200, 205)
PARKED = (130, 130, 135)
PED = (220, 40, 180)
FAN = (150, 190, 240)
CHOSEN = (255, 235, 40)
PANEL = (24, 24, 28)
TEXT = (235, 235, 235)
ALERT = (240, 70, 60)


class Camera:
    """World (x, y) [m] to pixels, centred on ``(x0, y0)`` and turned by ``-psi``."""

    def __init__(self, x0: float, y0: float, psi: float):
        self.x0, self.y0, self.c, self.s = x0, y0, np.cos(-psi), np.sin(-psi)

    def __call__(self, x, y) -> np.ndarray:
        dx, dy = np.asarray(x) - self.x0, np.asarray(y) - self.y0
        u = self.c * dx - self.s * dy
        v = self.s * dx + self.c * dy
        return np.stack([EGO_X * WIDTH + SCALE * u, 0.5 * ROAD_H - SCALE * v], axis=-1)


def _unwrap_about(s, s0: float, ring: float) -> np.ndarray:
    return s0 + np.mod(np.asarray(s, np.float64) - s0 + 0.5 * ring, ring) - 0.5 * ring


def draw(surface, view, road, params, names: dict | None = None, planner: str = "") -> None:
    """Draws ``view`` on ``surface`` (``WIDTH x HEIGHT``).

    Args:
        surface: a pygame Surface.
        view: the :class:`~jaxplan.play.session.View` to draw.
        road: the scene's :class:`~jaxplan.geometry.road.Road`.
        params: the scene's ``EnvParams`` (lanes, ring, the ego's size).
        names: ``env.action_names(...)`` (``{"lc": [...], "lk": [...]}``) for the panel.
        planner: the planner's name for the panel.
    """
    import pygame

    ring = float(params.ring_length)
    lanes, width = int(round(float(params.num_lanes))), float(params.lane_width)
    es = view.ego["s"]
    ex, ey, epsi = to_global(road, es, view.ego["l"], 0.0)
    rx, ry, rpsi = to_global(road, es, 0.0)
    cam = Camera(float(ex), float(ey), float(rpsi))
    surface.fill(GRASS, pygame.Rect(0, 0, WIDTH, ROAD_H))

    # Road surface, edges and dashed dividers.
    s = np.linspace(es - BEHIND, es + AHEAD, 151)
    half = 0.5 * lanes * width
    left, right = cam(*to_global(road, s, half)[:2]), cam(*to_global(road, s, -half)[:2])
    pygame.draw.polygon(surface, ROAD, np.concatenate([left, right[::-1]]).tolist())
    for edge in (left, right):
        pygame.draw.lines(surface, LINE, False, edge.tolist(), 2)
    for k in range(1, lanes):
        pts = cam(*to_global(road, s, half - k * width)[:2])
        for a in range(0, len(pts) - 1, 4):
            pygame.draw.line(surface, LINE, pts[a].tolist(), pts[a + 1].tolist(), 1)

    # The candidate fan, then the chosen trajectory on top.
    fs = _unwrap_about(view.fan_s, es, ring)
    fx, fy, _ = to_global(road, fs, view.fan_l)
    fan = cam(fx, fy)
    cp, cs = fan.shape[:2]
    i, j = view.action
    for a in range(cp):
        for b in range(cs):
            if (a, b) != (i, j):
                pygame.draw.lines(surface, FAN, False, fan[a, b].tolist(), 1)
    pygame.draw.lines(surface, CHOSEN, False, fan[i, j].tolist(), 3)

    # Vehicles, the human car marked, and pedestrians.
    o = view.others
    os_ = _unwrap_about(o["s"], es, ring)
    ox, oy, ohead = to_global(road, os_, o["l"], o["yaw"])
    corners = box_corners(ox, oy, ohead, o["length"], o["half_width"])
    for k in np.nonzero(o["active"])[0]:
        if not -BEHIND - 10 < os_[k] - es < AHEAD + 10:
            continue
        col = HUMAN if k == view.human else (PARKED if o["parked"][k] else OTHER)
        pygame.draw.polygon(surface, col, cam(corners[k, :, 0], corners[k, :, 1]).tolist())
    p = view.peds
    ps = _unwrap_about(p["s"], es, ring)
    px, py, _ = to_global(road, ps, p["l"])
    for k in np.nonzero(p["active"])[0]:
        c = cam(px[k], py[k])
        pygame.draw.circle(surface, PED, c.tolist(), max(int(SCALE * p["radius"][k]) + 1, 3))
    ego_c = box_corners(ex, ey, epsi + view.ego["yaw"], params.ego_length, params.ego_half_width)
    pygame.draw.polygon(surface, EGO, cam(ego_c[:, 0], ego_c[:, 1]).tolist())

    _panel(surface, view, names, planner)


def _panel(surface, view, names, planner) -> None:
    import pygame

    surface.fill(PANEL, pygame.Rect(0, ROAD_H, WIDTH, PANEL_H))
    font = pygame.font.Font(None, 24)
    small = pygame.font.Font(None, 20)
    i, j = view.action
    lc = names["lc"][i] if names else f"path {i}"
    lk = names["lk"][j] if names else f"speed {j}"
    t = view.terms
    o = view.others
    h = view.human
    lines = [
        f"t {view.t:5.1f} s    ego {view.ego['v']:5.2f} m/s    {planner} decides: "
        f"lane {lc}, speed {lk}",
        f"reward {t['reward']:+.3f}   safety F {t['safety']:+.3f}   efficiency E "
        f"{t['efficiency']:+.3f}   comfort C {t['comfort']:+.3f}",
        f"human car {o['v'][h]:5.2f} m/s   command {view.accel_cmd:+.1f} m/s^2, "
        f"lane {view.target_lane + 1}",
    ]
    for k, text in enumerate(lines):
        surface.blit(font.render(text, True, TEXT), (12, ROAD_H + 10 + 26 * k))
    help_ = (
        "up/down: accelerate/brake   left/right: change lane   P: pause   R: restart   Esc: quit"
    )
    surface.blit(small.render(help_, True, (160, 160, 160)), (12, ROAD_H + PANEL_H - 22))
    if view.status:
        big = pygame.font.Font(None, 40)
        msg = view.status.upper() + ("" if view.status == "paused" else "  -  R: restart")
        img = big.render(msg, True, ALERT if view.status != "paused" else TEXT)
        surface.blit(img, (WIDTH // 2 - img.get_width() // 2, 12))


def to_array(surface) -> np.ndarray:
    """The surface's pixels, ``(HEIGHT, WIDTH, 3)`` uint8."""
    import pygame

    return np.transpose(pygame.surfarray.array3d(surface), (1, 0, 2)).copy()

"""Drawing of the arm-washing task (top view): the table with a towel, the patient's other
arm lying on it (skin tone, tapering from the hand at the wrist to the shoulder, where the
body is), its skin cells clean or not yet washed, the soapy water droplets, the sponge at
the robot hand and the next waypoint; plus the shared heads-up display.

Calm and high contrast, no flashing: unwashed skin is a duller tone with grey speckles,
washed skin a bright clean tone with a white sheen. Everything is drawn in code with
`pygame.draw` and scales with the surface. `draw` only reads the task.
"""

from __future__ import annotations

import math
from typing import Any

import pygame

from game.mapping import ScreenView
from game.render import common
from game.tasks.armwash import DROPLET_LIFE_S, SPONGE_HALF_M

TABLE = (214, 222, 230)
TOWEL = (247, 249, 252)
TOWEL_STRIPE = (188, 208, 228)
SKIN_DIRTY = (196, 152, 122)
SPECKLE = (138, 118, 102)
SKIN_CLEAN = (248, 210, 178)
SHEEN = (255, 246, 236)
SKIN_HAND = (238, 196, 164)
OUTLINE = (92, 62, 44)
SHIRT = (96, 128, 168)
SHIRT_DARK = (64, 90, 124)
WATER = (150, 200, 236)
WATER_EDGE = (70, 130, 190)
FOAM = (255, 255, 255)
SPONGE = (244, 204, 72)
SPONGE_EDGE = (150, 112, 20)
SPONGE_PORE = (214, 170, 46)
PATH_DONE = common.GOOD
WAYPOINT = (120, 130, 145)

_GOLDEN = 0.6180339887498949


def _unit(ax: float, ay: float, bx: float, by: float) -> tuple[float, float]:
    d = math.hypot(bx - ax, by - ay)
    return ((bx - ax) / d, (by - ay) / d) if d > 0 else (1.0, 0.0)


def _band(view: ScreenView, task: Any, s0: float, s1: float, extra_m: float = 0.0,
          scale: float = 1.0, shift: float = 0.0) -> list[tuple[int, int]] | None:
    """Pixel polygon of the skin between arclengths s0 < s1 on one segment (± half width
    × scale + extra_m about a midline moved by shift × half width to the left)."""
    if s1 - s0 <= 1e-6:
        return None
    seg = 0 if 0.5 * (s0 + s1) <= task.elbow_s else 1
    (ax, ay), (bx, by) = task.arm_scene[seg], task.arm_scene[seg + 1]
    ux, uy = _unit(ax, ay, bx, by)
    nx, ny = -uy, ux
    pts_l, pts_r = [], []
    for s in (s0, s1):
        x, y = task.point_at(s)
        full = task.half_width_at(s)
        x, y = x + nx * shift * full, y + ny * shift * full
        hw = full * scale + extra_m
        pts_l.append(view.px(x + nx * hw, y + ny * hw))
        pts_r.append(view.px(x - nx * hw, y - ny * hw))
    return [pts_l[0], pts_l[1], pts_r[1], pts_r[0]]


def _arm_shape(surface: pygame.Surface, view: ScreenView, task: Any, colour, extra_m: float,
               scale: float = 1.0) -> None:
    """The whole arm's silhouette (both segments, rounded elbow and shoulder)."""
    for s0, s1 in ((0.0, task.elbow_s), (task.elbow_s, task.length_m)):
        poly = _band(view, task, s0, s1, extra_m, scale)
        if poly is not None:
            pygame.draw.polygon(surface, colour, poly)
    for s in (task.elbow_s, task.length_m):
        x, y = task.point_at(s)
        pygame.draw.circle(surface, colour, view.px(x, y),
                           view.length(task.half_width_at(s) * scale + extra_m))


def _body(surface: pygame.Surface, view: ScreenView, task: Any) -> None:
    """The patient's torso in a shirt beyond the shoulder (mostly outside the scene)."""
    (ex, ey), (sx, sy) = task.arm_scene[1], task.arm_scene[2]
    ux, uy = _unit(ex, ey, sx, sy)
    nx, ny = -uy, ux
    hw = task.half_width_at(task.length_m)
    # an oval torso, its side at the shoulder, long across the upper arm's direction
    cx, cy = sx + ux * 3.2 * hw, sy + uy * 3.2 * hw
    half_a, half_b = 3.4 * hw, 6.0 * hw
    oval = []
    for k in range(32):
        a = 2 * math.pi * k / 32
        ca, sa = math.cos(a) * half_a, math.sin(a) * half_b
        oval.append(view.px(cx + ux * ca + nx * sa, cy + uy * ca + ny * sa))
    pygame.draw.polygon(surface, SHIRT, oval)
    pygame.draw.polygon(surface, SHIRT_DARK, oval, max(2, view.length(0.004)))


def _hand(surface: pygame.Surface, view: ScreenView, task: Any) -> None:
    """The resting hand beyond the wrist: palm, four fingers and the thumb (palm down)."""
    (wx, wy), (ex, ey) = task.arm_scene[0], task.arm_scene[1]
    ux, uy = _unit(ex, ey, wx, wy)  # out of the wrist, away from the elbow
    nx, ny = -uy, ux
    hw = task.half_width_at(0.0)
    lw = max(2, view.length(0.004))
    palm_len, palm_half = 1.9 * hw, 1.05 * hw
    pcx, pcy = wx + ux * 0.9 * palm_len * 0.5, wy + uy * 0.9 * palm_len * 0.5
    palm = []
    for k in range(20):
        a = 2 * math.pi * k / 20
        ca, sa = math.cos(a) * 0.5 * palm_len, math.sin(a) * palm_half
        palm.append(view.px(pcx + ux * ca + nx * sa, pcy + uy * ca + ny * sa))
    finger_w = view.length(0.36 * hw)
    tips = []
    for j, (off, length) in enumerate(((-0.66, 1.05), (-0.22, 1.25), (0.22, 1.2),
                                       (0.64, 0.95))):
        bx = pcx + ux * 0.4 * palm_len + nx * off * palm_half
        by = pcy + uy * 0.4 * palm_len + ny * off * palm_half
        tx, ty = bx + ux * length * hw, by + uy * length * hw
        tips.append((j, (bx, by), (tx, ty)))
    thumb_b = (pcx + nx * 0.8 * palm_half, pcy + ny * 0.8 * palm_half)
    thumb_t = (thumb_b[0] + (ux + nx) * 0.75 * hw, thumb_b[1] + (uy + ny) * 0.75 * hw)
    tips.append((4, thumb_b, thumb_t))
    # outline pass, then the skin
    for colour, grow in ((OUTLINE, lw), (SKIN_HAND, 0)):
        for _, (bx, by), (tx, ty) in tips:
            pa, pb = view.px(bx, by), view.px(tx, ty)
            pygame.draw.line(surface, colour, pa, pb, 2 * (finger_w // 2 + grow))
            pygame.draw.circle(surface, colour, pb, finger_w // 2 + grow)
        if grow:
            pygame.draw.polygon(surface, colour, palm, 0)
            pygame.draw.polygon(surface, colour, palm, 2 * grow)
        else:
            pygame.draw.polygon(surface, colour, palm)


def _cell_shapes(view: ScreenView, task: Any) -> tuple:
    """The skin cells' pixel shapes, which depend only on the arm and the view: the elbow
    and shoulder discs (cell index, centre, radius), and per cell its skin polygons, its
    sheen polygon (None across the elbow) and its three speckles' centres; plus the
    speckles' radius [px]."""
    n = len(task.washed)
    elbow = task.elbow_s
    discs = []
    for k, s in ((min(n - 1, int(elbow / task.cell_m)), elbow), (n - 1, task.length_m)):
        x, y = task.point_at(s)
        discs.append((k, view.px(x, y), view.length(task.half_width_at(s))))
    cells = []
    for k in range(n):
        s0, s1 = task.cell_range(k)
        parts = ((s0, min(s1, elbow)), (max(s0, elbow), s1)) if s0 < elbow < s1 else ((s0, s1),)
        polys = [p for p in (_band(view, task, a, b) for a, b in parts) if p is not None]
        sheen = None if s0 < elbow < s1 else _band(view, task, s0, s1, 0.0, 0.16, 0.45)
        speckles = []
        for j in range(3):  # a few fixed grey speckles
            q = ((k * 3 + j + 1) * _GOLDEN) % 1.0
            r = ((k * 7 + j * 3 + 2) * _GOLDEN) % 1.0
            s = s0 + (0.15 + 0.7 * q) * (s1 - s0)
            px, py = task.point_at(s)
            seg = 0 if s <= elbow else 1
            (ax, ay), (bx, by) = task.arm_scene[seg], task.arm_scene[seg + 1]
            ux, uy = _unit(ax, ay, bx, by)
            off = (r - 0.5) * 1.3 * task.half_width_at(s)
            speckles.append(view.px(px - uy * off, py + ux * off))
        cells.append((polys, sheen, speckles))
    return discs, cells, max(1, view.length(0.005))


def _cells(surface: pygame.Surface, shapes: tuple, washed: list[bool]) -> None:
    """Each skin cell, washed (clean, sheen) or not (dull, speckled)."""
    discs, cells, dot = shapes
    for k, centre, radius in discs:
        pygame.draw.circle(surface, SKIN_CLEAN if washed[k] else SKIN_DIRTY, centre, radius)
    for k, (polys, sheen, speckles) in enumerate(cells):
        for poly in polys:
            pygame.draw.polygon(surface, SKIN_CLEAN if washed[k] else SKIN_DIRTY, poly)
        if washed[k]:
            if sheen is not None:
                pygame.draw.polygon(surface, SHEEN, sheen)
        else:
            for c in speckles:
                pygame.draw.circle(surface, SPECKLE, c, dot)


def _progress(surface: pygame.Surface, view: ScreenView, task: Any) -> None:
    """During a stroke: the midline wiped so far, and small marks at elbow and shoulder."""
    width = max(2, view.length(0.005))
    for s in (task.elbow_s, task.length_m):
        x, y = task.point_at(s)
        pygame.draw.circle(surface, WAYPOINT, view.px(x, y), view.length(0.018), width)
    if task.phase != "stroke" or task.progress_s <= 0.0:
        return
    pts = [view.px(*task.point_at(0.0))]
    if task.progress_s > task.elbow_s:
        pts.append(view.px(*task.point_at(task.elbow_s)))
    pts.append(view.px(*task.point_at(task.progress_s)))
    pygame.draw.lines(surface, PATH_DONE, False, pts, width)


def _water(surface: pygame.Surface, view: ScreenView, task: Any) -> None:
    """Droplets as soapy water: blue with a white highlight; they shrink as they dry."""
    for d in task.droplets:
        x, y = d.body.position
        age = task.t - d.born_s
        fade = min(1.0, max(0.0, (DROPLET_LIFE_S - age) / 1.5))
        r = max(1, int(view.length(d.shape.radius) * (0.4 + 0.6 * fade)))
        c = view.px(x, y)
        pygame.draw.circle(surface, WATER, c, r)
        pygame.draw.circle(surface, WATER_EDGE, c, r, 1)
        if r >= 4:
            pygame.draw.circle(surface, FOAM, (c[0] - r // 3, c[1] - r // 3), max(1, r // 3))


def _sponge(surface: pygame.Surface, view: ScreenView, task: Any) -> None:
    """The sponge at the hand, along the arm; lifted it casts a shadow and looks larger."""
    sx, sy, depth = task.hand_scene
    angle = task.sponge.angle
    ca, sa = math.cos(angle), math.sin(angle)
    lift = 0.0 if task.in_contact else min(1.0, max(0.0, (depth - 0.3) / 0.4))
    grow = 1.0 + 0.25 * lift
    hx, hy = SPONGE_HALF_M[0] * grow, SPONGE_HALF_M[1] * grow

    def corners(cx: float, cy: float, ex: float, ey: float) -> list[tuple[int, int]]:
        return [view.px(cx + ca * px_ - sa * py_, cy + sa * px_ + ca * py_)
                for px_, py_ in ((-ex, -ey), (ex, -ey), (ex, ey), (-ex, ey))]

    shadow = 0.01 + 0.05 * lift
    pygame.draw.polygon(surface, common.SHADOW, corners(sx + shadow, sy - shadow, hx, hy))
    if task.in_contact and task.on_arm:  # a foam rim where it wipes
        pygame.draw.polygon(surface, FOAM, corners(sx, sy, hx + 0.012, hy + 0.012))
    body = corners(sx, sy, hx, hy)
    pygame.draw.polygon(surface, SPONGE, body)
    for j in range(5):  # pores, fixed pattern
        qx = ((j + 1) * _GOLDEN) % 1.0 - 0.5
        qy = ((j * 3 + 2) * _GOLDEN) % 1.0 - 0.5
        pygame.draw.circle(surface, SPONGE_PORE,
                           view.px(sx + ca * qx * 1.4 * hx - sa * qy * 1.4 * hy,
                                   sy + sa * qx * 1.4 * hx + ca * qy * 1.4 * hy),
                           max(1, view.length(0.006)))
    pygame.draw.polygon(surface, SPONGE_EDGE, body, max(2, view.length(0.005)))


def _info(task: Any) -> tuple[str, ...]:
    """The task line's wordings, longest first (the trial's time left is the HUD's
    countdown)."""
    n = len(task.washed)
    if task.done:
        return ("Task complete",)
    if task.status != "ok":
        return ("Robot stopped",)
    if task.phase == "return":
        return ("Bring the sponge to the wrist and rest it on the arm",
                "Sponge to the wrist, on the arm")
    where = "elbow" if task.waypoint == 1 else "shoulder"
    washed = f"{sum(task.washed)}/{n} washed"
    if not task.in_contact:
        return (f"Wipe towards the {where}: {washed}   ·   press the sponge onto the skin",
                f"Press the sponge onto the skin   ·   {washed}",
                "Press the sponge onto the skin")
    if not task.on_arm:
        return (f"Wipe towards the {where}: {washed}   ·   back onto the arm",
                f"Back onto the arm   ·   {washed}", "Back onto the arm")
    return (f"Wipe towards the {where}: {washed}", f"Wipe to the {where}: {washed}")


#: the layers last drawn, one entry each: the arm's base (key, surface, the cells' pixel
#: shapes) and the base with the skin cells (key, surface); keyed by everything they draw,
#: so another arm, window size or washed cell replaces them
_BASE: list[tuple[tuple, pygame.Surface, tuple]] = []
_STATIC: list[tuple[tuple, pygame.Surface]] = []


def _static_layer(surface: pygame.Surface, view: ScreenView, task: Any) -> pygame.Surface:
    """The frame's parts that change only when a cell is washed: background, towel, body,
    arm, hand (the base, drawn once per arm and window size) and the skin cells (redrawn
    on the base from their cached shapes when a cell's state changes, a few times a
    stroke). A frame blits it in one go instead of mapping ~300 points."""
    base_key = (surface.get_size(), surface.get_bitsize(), view.rect,
                tuple(map(tuple, task.arm_scene)), task.length_m, task.elbow_s, task.cell_m,
                task.half_width_at(0.0), task.half_width_at(task.length_m))
    key = (base_key, tuple(task.washed))
    if _STATIC and _STATIC[0][0] == key:
        return _STATIC[0][1]
    x0, y0 = view.px(0.0, task.scene_size_m[1])
    x1, y1 = view.px(task.scene_size_m[0], 0.0)
    clip = pygame.Rect(x0, y0, x1 - x0, y1 - y0)
    if not (_BASE and _BASE[0][0] == base_key):
        base = pygame.Surface(surface.get_size(), 0, surface)
        common.scene_frame(base, view, TABLE)
        base.set_clip(clip)
        # a towel under the arm, with two calm stripes
        _arm_shape(base, view, task, TOWEL, 0.06, 1.0)
        _arm_shape(base, view, task, TOWEL_STRIPE, 0.045, 1.0)
        _arm_shape(base, view, task, TOWEL, 0.035, 1.0)
        _body(base, view, task)
        _arm_shape(base, view, task, OUTLINE, 0.004)
        _hand(base, view, task)
        base.set_clip(None)
        _BASE[:] = [(base_key, base, _cell_shapes(view, task))]
        _STATIC[:] = [(key, pygame.Surface(surface.get_size(), 0, surface))]
    layer = _STATIC[0][1]
    layer.blit(_BASE[0][1], (0, 0))
    layer.set_clip(clip)
    _cells(layer, _BASE[0][2], task.washed)
    layer.set_clip(None)
    _STATIC[:] = [(key, layer)]
    return layer


def draw(surface: pygame.Surface, task: Any, assets: Any = None) -> None:
    """Render the arm-washing task onto `surface` (any size); reads the task only."""
    view = common.view_for(surface, task)
    x0, y0 = view.px(0.0, task.scene_size_m[1])
    x1, y1 = view.px(task.scene_size_m[0], 0.0)
    surface.blit(_static_layer(surface, view, task), (0, 0))
    old_clip = surface.get_clip()
    surface.set_clip(pygame.Rect(x0, y0, x1 - x0, y1 - y0))
    _progress(surface, view, task)
    _water(surface, view, task)
    common.goal_marker(surface, view, task, 0.05)
    _sponge(surface, view, task)
    surface.set_clip(old_clip)
    pygame.draw.rect(surface, common.MUTED, pygame.Rect(x0, y0, x1 - x0, y1 - y0), 2)
    common.hud(surface, task, assets, _info(task))

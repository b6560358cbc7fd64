"""Shared drawing for the task scenes: the clinical palette (high contrast, calm colours,
no flashing), the scene-to-screen view, the hand cursor with its depth cue, the heads-up
display and the device-status banner. Functions only read the task they are given.

The heads-up display has two rows. The first: the title and level on the left; on the
right the score and trials done, the trial's countdown ("this try 0:12", in a pill: the
open trial's time left before its limit, `Task.trial_time_left_s`; muted between trials
and while paused, amber in its last `TRY_LOW_S`) and the session's clock ("time 0:45", or
"paused 0:45" while the session is paused at a stop). The second: the task's line on the
left, the grip gauge on the right. `hud_layout` places every piece for a width and makes
them fit without overlapping (smaller type, then shorter words, then an ellipsis); `hud`
draws that layout.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import pygame

from game.mapping import ScreenView

BG = (238, 242, 246)
INK = (20, 28, 40)
MUTED = (90, 100, 115)
PANEL = (255, 255, 255)
ACCENT = (0, 102, 204)
GOOD = (0, 135, 80)
BAD = (190, 40, 40)
WARN = (200, 120, 0)
WOOD = (150, 105, 65)
STEEL = (150, 158, 170)
HAND = (0, 90, 200)
HAND_GRIP = (230, 120, 0)
SHADOW = (170, 176, 186)

HUD_H = 64
#: bottom strip kept free for the play scene's buttons
FOOTER_H = 76


_FALLBACK_FONTS: dict[int, pygame.font.Font] = {}


def font(assets: Any, size: int) -> pygame.font.Font:
    """The assets' font, or (drawing without assets, as tests do) a cached default one."""
    if assets is not None and hasattr(assets, "font"):
        return assets.font(size)
    if not _FALLBACK_FONTS:
        pygame.register_quit(_FALLBACK_FONTS.clear)  # fonts die with pygame.quit()
    if not pygame.font.get_init():
        pygame.font.init()
    if size not in _FALLBACK_FONTS:
        _FALLBACK_FONTS[size] = pygame.font.Font(None, size)
    return _FALLBACK_FONTS[size]


def view_for(surface: pygame.Surface, task: Any) -> ScreenView:
    """The scene view below the heads-up display, with a margin."""
    w, h = surface.get_size()
    m = 16
    return ScreenView(task.scene_size_m,
                      (m, HUD_H + m, w - 2 * m, h - HUD_H - FOOTER_H - 2 * m))


def scene_frame(surface: pygame.Surface, view: ScreenView, colour=PANEL) -> None:
    """Fill the background and the scene rectangle."""
    surface.fill(BG)
    x0, y0 = view.px(0.0, view.scene_size_m[1])
    x1, y1 = view.px(view.scene_size_m[0], 0.0)
    pygame.draw.rect(surface, colour, pygame.Rect(x0, y0, x1 - x0, y1 - y0))
    pygame.draw.rect(surface, MUTED, pygame.Rect(x0, y0, x1 - x0, y1 - y0), 2)


def text(surface: pygame.Surface, assets: Any, s: str, pos: tuple[int, int], size: int = 28,
         colour=INK, anchor: str = "topleft") -> pygame.Rect:
    img = font(assets, size).render(s, True, colour)
    r = img.get_rect(**{anchor: pos})
    surface.blit(img, r)
    return r


#: the HUD's first row: type sizes [px] tried from the largest until the row fits
HUD_SIZES = (34, 30, 28, 26, 24)
#: the task line's type sizes [px] (its shorter wordings first, then smaller type)
INFO_SIZES = (24, 22, 20)
#: the HUD's side margin, the gap between its groups and between the right group's parts
#: [px]; the vertical centre of the first row [px]
HUD_MARGIN = 16
HUD_GAP = 24
HUD_PART_GAP = 16
HUD_ROW1_Y = 22
#: the trial countdown's pill: padding [px], and its colours (text, background) while the
#: trial's clock runs, in its last TRY_LOW_S [s], and when it stands still (paused, or
#: between trials)
TRY_PAD = (10, 3)
TRY_RUN = (ACCENT, (222, 236, 250))
TRY_LOW = ((150, 80, 0), (253, 240, 218))
TRY_STILL = (MUTED, (232, 236, 242))
TRY_LOW_S = 5.0
#: the clock's colour while the session is paused
PAUSED = (150, 80, 0)
#: the grip gauge: bar width and height [px], its label's type size [px]
GRIP_BAR = (220, 14)
GRIP_LABEL_SIZE = 22


def clock(seconds: float) -> str:
    """m:ss of a time left [s], rounded up: a countdown reads 0:00 only when it is out."""
    n = max(0, math.ceil(seconds - 1e-6))  # sums of 1/60 s frames miss whole seconds
    return f"{n // 60}:{n % 60:02d}"


def hud_clocks(task: Any) -> tuple[str, str | None]:
    """The HUD's two clocks as shown: the session's ("time 0:45"; "paused 0:45" while the
    session is paused) and the trial's countdown ("this try 0:12", from the task's
    `trial_time_left_s`; None once the task is done)."""
    left = max(0.0, task.duration_s - task.t)
    session = f"{'paused' if getattr(task, 'paused', False) else 'time'} {clock(left)}"
    if task.done:
        return session, None
    return session, f"this try {clock(task.trial_time_left_s)}"


@dataclass(frozen=True)
class HudText:
    """One text of the HUD: what, where (its pixel rectangle), type size and colour."""

    s: str
    rect: pygame.Rect
    size: int
    colour: tuple[int, int, int]


@dataclass(frozen=True)
class HudLayout:
    """Where `hud` draws each piece at one width (see the module docstring)."""

    title: HudText
    score: HudText
    trial: HudText | None
    trial_box: pygame.Rect | None
    clock: HudText
    info: HudText | None
    grip_label: HudText | None
    grip_bar: pygame.Rect | None
    #: the countdown pill's background colour
    trial_bg: tuple[int, int, int] | None = None

    def texts(self) -> list[HudText]:
        return [t for t in (self.title, self.score, self.trial, self.clock, self.info,
                            self.grip_label) if t is not None]

    def boxes(self) -> list[pygame.Rect]:
        """Every piece's rectangle (the countdown's pill rather than its text)."""
        out = [self.title.rect, self.score.rect, self.clock.rect]
        if self.trial_box is not None:
            out.append(self.trial_box)
        out += [t.rect for t in (self.info, self.grip_label) if t is not None]
        if self.grip_bar is not None:
            out.append(self.grip_bar)
        return out


def _ellipsis(f: pygame.font.Font, s: str, room: int) -> str:
    """`s`, cut with an ellipsis to fit `room` [px] in font `f` ("" if nothing fits)."""
    if f.size(s)[0] <= room:
        return s
    while s and f.size(s + "…")[0] > room:
        s = s[:-1]
    return s.rstrip() + "…" if s else ""


def hud_layout(width: int, task: Any, assets: Any = None,
               info: str | Sequence[str] = "") -> HudLayout:
    """Place the HUD's pieces for a surface `width` [px] wide. `info` is the task's line,
    or its wordings from the longest to the shortest (the first that fits is shown)."""
    w, m = width, HUD_MARGIN
    title = f"{task.title}  ·  level {task.level}"
    ok = sum(t.success for t in task.trials)
    scores = (f"score {task.score}   done {ok}/{len(task.trials)}",
              f"{task.score} pts   {ok}/{len(task.trials)}")
    session, trial = hud_clocks(task)
    pad_x, pad_y = TRY_PAD
    # the first row: the largest type, then the shorter score words, in which all fits
    size, score = HUD_SIZES[-1], scores[-1]
    for size, score in [(z, s) for s in scores for z in HUD_SIZES]:
        f = font(assets, size)
        need = (2 * m + f.size(title)[0] + HUD_GAP + f.size(score)[0] + HUD_PART_GAP
                + f.size(session)[0])
        if trial is not None:
            need += f.size(trial)[0] + 2 * pad_x + HUD_PART_GAP
        if need <= w:
            break
    f = font(assets, size)

    def place(s: str, right: int, colour) -> HudText:
        r = pygame.Rect((0, 0), f.size(s))
        r.midright = (right, HUD_ROW1_Y)
        return HudText(s, r, size, colour)

    clock_t = place(session, w - m, PAUSED if getattr(task, "paused", False) else INK)
    x = clock_t.rect.left - HUD_PART_GAP
    trial_t = trial_box = trial_bg = None
    if trial is not None:
        still = getattr(task, "paused", False) or not task.trial_open
        colours = (TRY_STILL if still else TRY_LOW
                   if task.trial_time_left_s <= TRY_LOW_S else TRY_RUN)
        trial_t, trial_bg = place(trial, x - pad_x, colours[0]), colours[1]
        trial_box = trial_t.rect.inflate(2 * pad_x, 2 * pad_y)
        x = trial_box.left - HUD_PART_GAP
    score_t = place(score, x, INK)
    title_s = _ellipsis(f, title, score_t.rect.left - HUD_GAP - m)
    r = pygame.Rect((0, 0), f.size(title_s))
    r.midleft = (m, HUD_ROW1_Y)
    title_t = HudText(title_s, r, size, INK)
    # the second row: the grip gauge on the right, the task line in the room left of it
    info_right = w - m
    grip_t = bar = None
    hand = getattr(task, "hand", None)
    if hand is not None:
        bw, bh = GRIP_BAR
        bar = pygame.Rect(w - m - bw, 42, bw, bh)
        g = f"grip {hand.grip_force_n:4.0f} N"
        gr = pygame.Rect((0, 0), font(assets, GRIP_LABEL_SIZE).size(g))
        gr.topright = (bar.left - 8, bar.top - 3)
        grip_t = HudText(g, gr, GRIP_LABEL_SIZE, MUTED)
        info_right = gr.left - HUD_GAP
    info_t = None
    wordings = [info] if isinstance(info, str) else list(info)
    wordings = [s for s in wordings if s]
    if wordings:
        room = info_right - m
        tries = [(s, INFO_SIZES[0]) for s in wordings] + [(wordings[-1], z)
                                                          for z in INFO_SIZES[1:]]
        for s, z in tries:
            if font(assets, z).size(s)[0] <= room:
                break
        else:
            s = _ellipsis(font(assets, z), wordings[-1], room)
        if s:
            info_t = HudText(s, pygame.Rect((m, 42), font(assets, z).size(s)), z, MUTED)
    return HudLayout(title_t, score_t, trial_t, trial_box, clock_t, info_t, grip_t, bar,
                     trial_bg)


def hud(surface: pygame.Surface, task: Any, assets: Any = None,
        info: str | Sequence[str] = "") -> None:
    """The heads-up display (see the module docstring) and the device or end banner;
    `info` is the task's line, or its wordings from the longest to the shortest."""
    w, _ = surface.get_size()
    pygame.draw.rect(surface, PANEL, pygame.Rect(0, 0, w, HUD_H))
    pygame.draw.line(surface, MUTED, (0, HUD_H), (w, HUD_H), 2)
    lay = hud_layout(w, task, assets, info)
    if lay.trial_box is not None and lay.trial is not None:
        pygame.draw.rect(surface, lay.trial_bg, lay.trial_box, border_radius=8)
        pygame.draw.rect(surface, lay.trial.colour, lay.trial_box, 2, border_radius=8)
    for t in lay.texts():
        surface.blit(font(assets, t.size).render(t.s, True, t.colour), t.rect)
    hand = task.hand
    if lay.grip_bar is not None and hand is not None:
        bar = lay.grip_bar
        g = min(1.0, hand.grip_force_n / 60.0)
        pygame.draw.rect(surface, (225, 229, 235), bar)
        pygame.draw.rect(surface, HAND_GRIP if task.grip.closed else ACCENT,
                         pygame.Rect(bar.x, bar.y, int(bar.w * g), bar.h))
        pygame.draw.rect(surface, MUTED, bar, 1)
    words = device_banner(task.hand)
    if words is not None:
        banner(surface, assets, words[0], words[1])
    elif task.done:
        banner(surface, assets, "Well done — task complete", GOOD)


def device_banner(hand: Any, resume_hint: str = "the therapist resumes with G held 1 s"
                  ) -> tuple[str, tuple[int, int, int]] | None:
    """The banner for every state of the device that is not "free to move": (words,
    colour), or None while the robot runs. `hand` is a `HandState` (or None: nothing to
    say yet). A latched stop says which and who resumes; a reset robot that is still
    braked says so, for as long as it lasts."""
    if hand is None:
        return None
    if hand.status == "estop":
        return f"Robot stopped (emergency stop) — {resume_hint}", BAD
    if hand.status == "protective_stop":
        return f"Robot stopped (protective stop) — {resume_hint}", BAD
    if hand.status == "fault":
        return "Robot fault — it stays braked; the therapist checks the robot", BAD
    if hand.holding and hand.events:  # braked with no stop ever: starting up, a moment
        return f"Robot braked after reset — {resume_hint}", WARN
    return None


def banner(surface: pygame.Surface, assets: Any, s: str, colour) -> None:
    """A framed message across the middle of the screen; long words wrap onto a second
    line and shrink, never past the frame."""
    w, h = surface.get_size()
    r = pygame.Rect(0, 0, min(w - 40, 1000), 96)
    r.center = (w // 2, h // 2)
    pygame.draw.rect(surface, PANEL, r, border_radius=10)
    pygame.draw.rect(surface, colour, r, 4, border_radius=10)
    fit_text(surface, assets, s, r.inflate(-28, -12), 34, colour, anchor="center")


def wrap_lines(assets: Any, s: str, size: int, width_px: int) -> list[str]:
    """`s` broken at spaces into lines no wider than `width_px` at `size` (a single word
    wider than that stays on its own line)."""
    f = font(assets, size)
    lines: list[str] = []
    for word in s.split():
        if lines and f.size(lines[-1] + " " + word)[0] <= width_px:
            lines[-1] += " " + word
        else:
            lines.append(word)
    return lines or [""]


def fit_text(surface: pygame.Surface, assets: Any, s: str, rect: pygame.Rect,
             size: int = 28, colour=INK, anchor: str = "topleft",
             min_size: int = 16) -> pygame.Rect:
    """Draw `s` inside `rect`: wrapped onto as many lines as fit, shrinking the font
    from `size` down to `min_size` until it fits; what still does not fit is cut with
    '…'. `anchor` is "topleft" or "center" (of the block in `rect`). Returns the union
    of the drawn lines' rectangles."""
    for sz in range(size, min_size - 1, -2):
        lines = wrap_lines(assets, s, sz, rect.w)
        line_h = font(assets, sz).get_linesize()
        if len(lines) * line_h <= rect.h and all(font(assets, sz).size(ln)[0] <= rect.w
                                                 for ln in lines):
            break
    else:
        sz = min_size
        line_h = font(assets, sz).get_linesize()
        n = max(1, rect.h // line_h)
        lines = wrap_lines(assets, s, sz, rect.w)
        if len(lines) > n:
            lines = lines[:n]
            lines[-1] += " …"
        f = font(assets, sz)
        lines = [_elide(f, ln, rect.w) for ln in lines]
    top = rect.y if anchor == "topleft" else rect.centery - len(lines) * line_h // 2
    drawn: pygame.Rect | None = None
    for i, ln in enumerate(lines):
        y = top + i * line_h
        pos = (rect.x, y) if anchor == "topleft" else (rect.centerx, y + line_h // 2)
        r = text(surface, assets, ln, pos, sz, colour, anchor=anchor if anchor == "topleft"
                 else "center")
        drawn = r if drawn is None else drawn.union(r)
    return drawn if drawn is not None else pygame.Rect(rect.topleft, (0, 0))


def _elide(f: pygame.font.Font, s: str, width_px: int) -> str:
    if f.size(s)[0] <= width_px:
        return s
    while s and f.size(s + "…")[0] > width_px:
        s = s[:-1]
    return s + "…"


def hand_cursor(surface: pygame.Surface, view: ScreenView, task: Any,
                radius_m: float = 0.035) -> None:
    """The hand at its scene position; size and shadow show depth (near = larger)."""
    sx, sy, depth = task.hand_scene
    scale = 1.25 - 0.5 * min(1.0, max(0.0, depth))
    r = max(6, int(view.length(radius_m) * scale))
    cx, cy = view.px(sx, sy)
    pygame.draw.circle(surface, SHADOW, (cx + r // 3, cy + r // 2), r)
    colour = HAND_GRIP if task.grip.closed else HAND
    pygame.draw.circle(surface, colour, (cx, cy), r)
    pygame.draw.circle(surface, INK, (cx, cy), r, 3)


def goal_marker(surface: pygame.Surface, view: ScreenView, task: Any,
                radius_m: float = 0.06) -> None:
    """A calm ring around the current goal (no flashing)."""
    g = task.goal()
    if g is None:
        return
    sx, sy, _ = task.map.to_scene(g.position_m)
    pygame.draw.circle(surface, ACCENT, view.px(sx, sy), view.length(radius_m), 4)


def force_bar(surface: pygame.Surface, bar: pygame.Rect, force_n: float, limit_n: float,
              full_n: float) -> None:
    """The measured force [N] as a bar on the 0 … `full_n` scale (the device's force stop),
    red over `limit_n`, with the limit marked; drawing only."""
    pygame.draw.rect(surface, (225, 229, 235), bar)
    fill = int(bar.w * min(1.0, force_n / full_n))
    pygame.draw.rect(surface, BAD if force_n > limit_n else ACCENT,
                     pygame.Rect(bar.x, bar.y, fill, bar.h))
    lx = bar.x + int(bar.w * min(1.0, limit_n / full_n))
    pygame.draw.line(surface, INK, (lx, bar.y - 6), (lx, bar.bottom + 6), 3)
    pygame.draw.rect(surface, MUTED, bar, 1)


def header_band(surface: pygame.Surface) -> None:
    """The white band of a scene's header, HUD_H high, with its rule."""
    w = surface.get_width()
    pygame.draw.rect(surface, PANEL, pygame.Rect(0, 0, w, HUD_H))
    pygame.draw.line(surface, MUTED, (0, HUD_H), (w, HUD_H), 2)

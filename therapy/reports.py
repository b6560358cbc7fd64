"""Progress reports for one patient (issue 5, "Reports"; issue 14: trends per task and
level, grip strength from grip tests, every measure explained against a healthy range).

``build_report(db_path, patient_id, out_path)`` reads the patient's sessions from
``therapy.records`` and draws, with matplotlib:

* trends over sessions (x = session number, as in the table) of the score (sum of trial
  points), mean movement time, mean SPARC and mean path-length ratio — **one line per
  task and level** ("shelves L1"), a trend point being one session's value for that task
  at that level (a session whose trials belong to several tasks gives a point to each:
  ``session_groups``) — and of the workspace volume [L] (from the workspace
  calibrations only, one line per robot) and the grip strength [N] (from the grip tests
  only, ``therapy.grip_test``: the best of three maximal squeezes; a best at the grip
  sensor's full scale is drawn as ▲ and said "≥ 200 N (sensor's full scale)"). The
  healthy virtual patient's range (``therapy.norms``, ``assets/norms/healthy.toml``) is
  shaded behind each line of the norms' level on the same robot;
* every measure of each task's latest session, of the latest calibration and of the
  latest grip test in one line, with the healthy range next to the patient's value
  (``measure_sections``: "SPARC −1.6 (healthy −1.5 … −1.4): smoothness of the speed
  profile, closer to 0 is smoother");
* the hand paths of the latest session (x-y and y-z projections of each trial);
* a table of every session (date, task, level, robot help, trials, successes, score, how
  it ended, device stops, which trends it is in).

**Which sessions are points of the game trends** (``counts_in_trends``, the one rule, used
by the PDF/PNG report and the window's image alike): game sessions that ran to their end.
Calibration and passive-motion sessions (no game play, no score) and sessions that ended
early (``end_reason`` "ended_by_therapist"), were interrupted, or never ended
(``ended_at`` NULL) are listed in the table but never plotted in them; a session ended
before ``end_reason`` existed (None with ``ended_at`` set) counts as completed. The
workspace and grip trends are measurements, not games: their points are the calibrations
(``Records.calibrations_for``: the latest one with a positive volume per session; 0 m³ is
an artefact, never a point) and the grip tests (``Records.grip_tests_for``), at the number
of the session they were stored with (one not stored with a session: at the latest
session started before it was made). ``trend_lines(summaries, key)`` gives the lines of
one trend.

A ``.pdf`` output is a multi-page document (``PdfPages``: trends, measures, hand paths,
sessions); a ``.png`` output is one tall figure. The numbers behind the plots come from
the pure helpers ``session_summaries`` / ``trend_lines`` / ``measure_sections`` so they
can be checked without drawing anything.

``report_image(db_path, patient_id, size_px, session_id=None)`` draws the one-screen
summary for the window (``summary_figure``: a header with the lines' colour key, trend
panels and one session's hand paths, by default the latest session that has some)
off-screen with matplotlib's Agg canvas and returns it as an RGB ``uint8`` array of shape
(h, w, 3); ``game.render.report_view`` turns it into a surface. Its text is never smaller than
``IMAGE_MIN_TEXT_PX`` pixels: the layout is computed in pixels and a small image shows
fewer panels rather than smaller text (``IMAGE_FONT_PX``).

Identifiers of the records (``error_aug``, ``aan``, ``protective_stop``, ...) are shown
by their plain names (``REPORT_NAMES``); ``game.labels`` has the window's table, but
``therapy`` never imports ``game``.

matplotlib is imported inside ``build_report`` and ``report_image`` only, never at import
time; ``report_image`` uses a ``Figure`` on its own ``FigureCanvasAgg`` (no pyplot, no
global figure state, no backend switch), so it is safe inside a running pygame window.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from therapy.grip_test import GRIP_FULL_SCALE_N
from therapy.norms import (
    GAME_MEASURES,
    GRIP,
    MEASURES,
    WORKSPACE,
    Norms,
    default_norms,
    duration_note,
    measure_line,
    range_words,
    session_values,
)
from therapy.records import Records

SUFFIXES = (".pdf", ".png")

#: (key, panel title, unit, factor from the SI value to the unit) of the trend panels, in
#: drawing order; the game trends' keys are ``therapy.norms`` measure keys
TRENDS: tuple[tuple[str, str, str, float], ...] = (
    ("score", "Score", "points", 1.0),
    ("movement_time_s", "Mean movement time", "s", 1.0),
    ("sparc", "Mean SPARC (closer to 0 = smoother)", "SPARC", 1.0),
    ("path_length_ratio", "Mean path-length ratio", "ratio", 1.0),
    ("workspace_volume_m3", "Workspace volume (calibrations)", "L", 1000.0),
    ("grip_best_n", "Grip strength (grip tests, best of 3)", "N", 1.0),
)
#: the trends of game play: one line per task and level
GAME_TRENDS = ("score", "movement_time_s", "sparc", "path_length_ratio")
#: the trend panels' titles in the window's image (short: the text there is large)
IMAGE_TITLES: dict[str, str] = {
    "score": "Score (points)", "movement_time_s": "Movement time (s)",
    "sparc": "Smoothness (SPARC)", "path_length_ratio": "Path-length ratio",
    "workspace_volume_m3": "Workspace (L)", "grip_best_n": "Grip best (N)",
}

#: plain names of the identifiers the report shows (kept here: ``therapy`` must not
#: import ``game.labels``): robot-help modes and session modes, how a session ended
#: (``how_ended``), and the device's stop states
REPORT_NAMES: dict[str, dict[str, str]] = {
    "mode": {"off": "no robot help", "none": "no robot help", "assist": "assist",
             "resist": "resist", "channel": "guide channel",
             "error_aug": "error augmentation", "aan": "assist as needed",
             "passive": "passive motion", "calibration": "calibration", "game": "game",
             "assessment": "assessment"},
    "end": {"completed": "completed", "ended_by_therapist": "ended early",
            "interrupted": "interrupted", "open": "not ended"},
    "stop": {"protective_stop": "protective stop", "estop": "emergency stop",
             "fault": "fault"},
}

#: session modes that are no game play (no score, no trials of a task): never points of
#: the game trends
NON_TREND_MODES = ("calibration", "passive", "assessment")
#: the colours of the game trends' lines (task and level), in order of first appearance;
#: the measurement trends (workspace, grip) are dark grey
LINE_COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple",
                "tab:brown", "tab:pink", "tab:olive", "tab:cyan")
MEASURED_COLOUR = "0.25"
#: the workspace lines' markers, one per robot
ROBOT_MARKERS = ("o", "s", "D")
#: the healthy range's shade (alpha of the line's colour)
BAND_ALPHA = 0.14


def display_name(kind: str, key: Any) -> str:
    """``key``'s plain name in ``REPORT_NAMES[kind]``; an unknown key is shown with its
    underscores replaced, never as a bare identifier; None is ""."""
    if key is None:
        return ""
    key = str(key)
    return REPORT_NAMES[kind].get(key, key.replace("_", " "))


def how_ended(session: Mapping[str, Any]) -> str:
    """How a session (a ``Records.sessions_for`` dict or a ``session_summaries`` dict)
    ended: its ``end_reason`` ("completed", "ended_by_therapist", "interrupted"), or,
    without one, "completed" if it has ``ended_at`` (recorded before ``end_reason``
    existed) and "open" if not (still running, or left open by a crash)."""
    reason = session.get("end_reason")
    if reason:
        return str(reason)
    return "completed" if session.get("ended_at") else "open"


def counts_in_trends(session: Mapping[str, Any]) -> bool:
    """True if ``session`` (a ``Records.sessions_for`` or ``session_summaries`` dict) is
    a point of the game trends: not a calibration or passive session
    (``NON_TREND_MODES``) and it ran to its end (``how_ended`` is "completed")."""
    return session.get("mode") not in NON_TREND_MODES and how_ended(session) == "completed"


def line_label(task: str, level: int | None) -> str:
    """A game trend line's label: "shelves L1" ("shelves" when the level is unknown)."""
    return task if level is None else f"{task} L{level}"


def _finite(v: Any) -> float | None:
    if v is None or isinstance(v, bool):
        return None
    try:
        x = float(v)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def _level(params: Mapping[str, Any]) -> int | None:
    v = params.get("level")
    try:
        return int(v) if v is not None and float(v) == int(v) else None
    except (TypeError, ValueError):
        return None


def _trial_task(trial: Mapping[str, Any], default: str) -> str:
    """The task a trial belongs to: its own ``game`` (top level or in ``extra``) if it
    says, else its session's."""
    extra = trial.get("extra") if isinstance(trial.get("extra"), dict) else {}
    task = trial.get("game") or extra.get("game") or trial.get("task") or extra.get("task")
    return str(task) if task else default


def session_groups(trials: list[dict[str, Any]], task: str, level: int | None
                   ) -> list[dict[str, Any]]:
    """A game session's trials by the task they belong to (``_trial_task``; one group
    for a one-task session), in order of first appearance: dicts with ``task``,
    ``level``, ``label``, ``trials`` (count) and the ``therapy.norms.session_values`` of
    the group. A session without trials gives one empty group (score 0)."""
    by: dict[str, list[dict[str, Any]]] = {}
    for t in trials:
        by.setdefault(_trial_task(t, task), []).append(t)
    if not by:
        by[task] = []
    return [{"task": k, "level": level, "label": line_label(k, level), "trials": len(v),
             **session_values(v)} for k, v in by.items()]


def _stops(records: Records, session_id: int) -> dict[str, int]:
    """{device stop type: count} of the session's events (``REPORT_NAMES["stop"]``)."""
    out: dict[str, int] = {}
    for ev in records.events_for(session_id):
        if ev["type"] in REPORT_NAMES["stop"]:
            out[ev["type"]] = out.get(ev["type"], 0) + 1
    return out


def _owner_index(item: Mapping[str, Any], sessions: list[dict[str, Any]],
                 index_of: dict[int, int]) -> int | None:
    """The index of the session a calibration or grip test belongs to: the one it was
    stored with, else the latest session started at or before it was made (the first
    session if it predates all)."""
    sid = item.get("session_id")
    if sid is not None and sid in index_of:
        return index_of[sid]
    if not sessions:
        return None
    made = str(item.get("created_at") or "")
    before = [i for i, s in enumerate(sessions) if str(s["started_at"]) <= made]
    return before[-1] if before else 0


def session_summaries(records: Records, patient_id: str) -> list[dict[str, Any]]:
    """One dict per session of the patient (every session, whether or not it is a trend
    point), in start order: ``session_id``, ``index`` (0-based; the session number shown
    is ``index`` + 1), ``started_at``, ``date``, ``ended_at``, ``end_reason`` (as
    recorded, None if absent), ``end`` (``how_ended``), ``in_trends``
    (``counts_in_trends``), ``task``, ``level`` (a game's, else None), ``label``,
    ``robot``, ``mode``, ``assist`` (the robot-help mode of a game, else None),
    ``duration_s`` (the planned length, None if not recorded), ``trials``, ``groups``
    (``session_groups``; [] for a session that is no game), the session's
    ``therapy.norms.session_values`` over all its trials (``score``, ``successes``,
    ``movement_time_s``, ``path_length_ratio``, ``sparc``, ``ldlj``, ``peak_speed_mps``;
    score and successes as ints), ``workspace_volume_m3`` (its latest calibration with a
    positive volume, else None) and ``workspace_source`` ("calibration" or "none"),
    ``grip_best_n``, ``grip_tries_n``, ``grip_full_scale_n``, ``grip_at_full_scale`` (its
    latest grip test; None / [] without one), ``stops`` ({device stop type: count}),
    ``spasticity`` (its latest spasticity test, ``Records.spasticity_tests_for``, or None).
    Unknown patient: ``ValueError``."""
    try:
        sessions = records.sessions_for(patient_id)
        calibrations = records.calibrations_for(patient_id)
        grips = records.grip_tests_for(patient_id)
        spasticity = records.spasticity_tests_for(patient_id)
    except LookupError as e:
        raise ValueError(f"unknown patient {patient_id!r}") from e
    index_of = {s["id"]: i for i, s in enumerate(sessions)}
    cal_of: dict[int, dict[str, Any]] = {}
    for c in calibrations:  # ordered by created_at, id: the later one wins
        v = _finite(c.get("volume_m3"))
        i = _owner_index(c, sessions, index_of)
        if v is not None and v > 0.0 and i is not None:
            cal_of[i] = c
    grip_of: dict[int, dict[str, Any]] = {}
    for g in grips:
        i = _owner_index(g, sessions, index_of)
        if i is not None:
            grip_of[i] = g
    spast_of: dict[int, dict[str, Any]] = {}
    for t in spasticity:
        i = _owner_index(t, sessions, index_of)
        if i is not None:
            spast_of[i] = t
    out: list[dict[str, Any]] = []
    for i, s in enumerate(sessions):
        trials = records.trials_for(s["id"])
        params = s.get("params") or {}
        game = params.get("game") or params.get("task")
        task = str(game) if game else display_name("mode", s["mode"])
        is_game = s["mode"] not in NON_TREND_MODES
        level = _level(params) if is_game else None
        values = session_values(trials)
        cal, grip = cal_of.get(i), grip_of.get(i)
        out.append({
            "session_id": s["id"],
            "index": i,
            "started_at": s["started_at"],
            "date": str(s["started_at"])[:16].replace("T", " "),
            "ended_at": s.get("ended_at"),
            "end_reason": s.get("end_reason"),
            "end": how_ended(s),
            "in_trends": counts_in_trends(s),
            "task": task,
            "level": level,
            "label": line_label(task, level) if is_game else task,
            "robot": s["robot"],
            "mode": s["mode"],
            "assist": params.get("assist") if s["mode"] == "game" else None,
            "duration_s": _finite(params.get("duration_s")),
            "trials": len(trials),
            "groups": session_groups(trials, task, level) if is_game else [],
            **values,
            "score": int(values["score"] or 0),
            "successes": int(values["successes"] or 0),
            "workspace_volume_m3": None if cal is None else float(cal["volume_m3"]),
            "workspace_source": "none" if cal is None else "calibration",
            "grip_best_n": None if grip is None else float(grip["best_n"]),
            "grip_tries_n": [] if grip is None else [float(v) for v in grip["tries_n"]],
            "grip_full_scale_n": None if grip is None else float(grip["full_scale_n"]),
            "grip_at_full_scale": bool(grip and grip["at_full_scale"]),
            "stops": _stops(records, s["id"]),
            "spasticity": spast_of.get(i),
        })
    return out


@dataclass
class TrendLine:
    """One line of a trend: its label, its identity (``("game", task, level)``,
    ``("workspace", robot)`` or ``("grip",)``), its points (session numbers, SI values),
    the summaries of its points' sessions, and per point whether it is a lower bound (a
    grip at the sensor's full scale)."""

    label: str
    ident: tuple[Any, ...]
    xs: list[int] = field(default_factory=list)
    ys: list[float] = field(default_factory=list)
    sessions: list[dict[str, Any]] = field(default_factory=list)
    lower_bound: list[bool] = field(default_factory=list)

    def add(self, s: dict[str, Any], y: float, lower_bound: bool = False) -> None:
        self.xs.append(int(s["index"]) + 1)
        self.ys.append(float(y))
        self.sessions.append(s)
        self.lower_bound.append(lower_bound)


def trend_lines(summaries: list[dict[str, Any]], key: str) -> list[TrendLine]:
    """The lines of the trend of ``key`` (a ``TRENDS`` key; SI values as in the
    summaries), in order of first appearance. Game trends (``GAME_TRENDS``): one line per
    (task, level) over the sessions that ``counts_in_trends``, a point per session group
    with a finite value. Workspace: one line per robot over the sessions with a
    calibration of positive volume. Grip: one line over the sessions with a grip test
    (its points at the full scale are lower bounds). Session number = ``index`` + 1, as
    in the table."""
    lines: dict[tuple[Any, ...], TrendLine] = {}
    for s in summaries:
        if key in GAME_TRENDS:
            if not counts_in_trends(s):
                continue
            for g in s["groups"]:
                v = _finite(g.get(key))
                if v is None:
                    continue
                ident = ("game", g["task"], g["level"])
                lines.setdefault(ident, TrendLine(g["label"], ident)).add(s, v)
        elif key == WORKSPACE.key:
            v = _finite(s.get(key))
            if v is not None and v > 0.0:
                ident = ("workspace", s["robot"])
                lines.setdefault(ident, TrendLine(s["robot"], ident)).add(s, v)
        elif key == GRIP.key:
            v = _finite(s.get(key))
            if v is not None:
                lines.setdefault(("grip",), TrendLine("grip test", ("grip",))).add(
                    s, v, bool(s.get("grip_at_full_scale")))
        else:
            raise ValueError(f"unknown trend {key!r}; trends: "
                             f"{', '.join(k for k, *_ in TRENDS)}")
    return list(lines.values())


def has_trend(summaries: list[dict[str, Any]], key: str) -> bool:
    return any(ln.xs for ln in trend_lines(summaries, key))


def line_colours(summaries: list[dict[str, Any]]) -> dict[tuple[Any, ...], str]:
    """The colour of every game trend line (by its ``ident``), the same in every panel,
    in order of first appearance."""
    out: dict[tuple[Any, ...], str] = {}
    for s in summaries:
        if counts_in_trends(s):
            for g in s["groups"]:
                ident = ("game", g["task"], g["level"])
                if ident not in out:
                    out[ident] = LINE_COLOURS[len(out) % len(LINE_COLOURS)]
    return out


def _line_style(line: TrendLine, colours: dict[tuple[Any, ...], str],
                robots: list[str]) -> tuple[str, str]:
    """(colour, marker) of a line."""
    if line.ident[0] == "game":
        return colours.get(line.ident, LINE_COLOURS[0]), "o"
    if line.ident[0] == "workspace":
        i = robots.index(line.ident[1]) if line.ident[1] in robots else 0
        return MEASURED_COLOUR, ROBOT_MARKERS[i % len(ROBOT_MARKERS)]
    return MEASURED_COLOUR, "o"


def healthy_band(line: TrendLine, key: str, norms: Norms | None
                 ) -> tuple[float, float] | None:
    """The healthy range [SI] shaded behind ``line``: game lines at the norms' level
    whose sessions were all on one robot (score and successes: scaled to the sessions'
    length, when they all had the same); a workspace line: its robot's; the grip line:
    the healthy grip test's. None without one."""
    if norms is None or not line.sessions:
        return None
    if line.ident[0] == "workspace":
        return norms.workspace.get(line.ident[1])
    if line.ident[0] == "grip":
        return norms.grip
    _, task, level = line.ident
    robots = {s["robot"] for s in line.sessions}
    if level != norms.level or len(robots) != 1:
        return None
    duration = None
    if MEASURES[key].total:
        lengths = {s.get("duration_s") for s in line.sessions}
        if len(lengths) != 1 or None in lengths:
            return None
        duration = lengths.pop()
    return norms.session_range(robots.pop(), task, key, duration)


def _draw_band(ax: Any, band: tuple[float, float] | None, factor: float, colour: str,
               lw: float = 1.0) -> None:
    """The healthy range behind a line: shaded between dashed edges in the line's colour
    (a single value, or a range too narrow to shade: one dashed line)."""
    if band is None:
        return
    lo, hi = band[0] * factor, band[1] * factor
    if hi - lo > 1e-9 * max(1.0, abs(hi)):
        ax.axhspan(lo, hi, color=colour, alpha=BAND_ALPHA, lw=0, zorder=0)
    for y in {lo, hi}:
        ax.axhline(y, color=colour, alpha=0.55, lw=lw, ls="--", zorder=1)


def _check_out_path(out_path: str | Path) -> Path:
    path = Path(out_path)
    if path.suffix.lower() not in SUFFIXES:
        raise ValueError(f"report file must end in {' or '.join(SUFFIXES)}, got {str(path)!r}")
    return path


def _session_axis(ax: Any, xs: list[int], summaries: list[dict[str, Any]],
                  mark: int | None, nbins: int | str = "auto") -> None:
    """The x axis of a trend: session numbers, whole numbers only, over the plotted
    sessions and the marked one (all sessions if none is plotted)."""
    from matplotlib.ticker import MaxNLocator

    span = list(xs) + ([mark + 1] if mark is not None else [])
    if not span:
        span = [1, max(1, len(summaries))]
    ax.set_xlim(min(span) - 0.5, max(span) + 0.5)
    ax.xaxis.set_major_locator(MaxNLocator(nbins=nbins, integer=True, min_n_ticks=1))


def _robots(summaries: list[dict[str, Any]]) -> list[str]:
    return list(dict.fromkeys(s["robot"] for s in summaries))


def _plot_lines(ax: Any, summaries: list[dict[str, Any]], key: str, factor: float,
                norms: Norms | None, lw: float, ms: float, label: bool,
                bands: list[float] | None = None) -> tuple[list[int], list[float]]:
    """Draw the lines of ``key`` with their healthy bands; returns every point drawn
    (session numbers, values in the unit); the bands' edges (in the unit) are added to
    ``bands``."""
    colours, robots = line_colours(summaries), _robots(summaries)
    xs_all: list[int] = []
    ys_all: list[float] = []
    for line in trend_lines(summaries, key):
        colour, marker = _line_style(line, colours, robots)
        band = healthy_band(line, key, norms)
        _draw_band(ax, band, factor, colour, lw=lw * 0.75)
        if band is not None and bands is not None:
            bands += [band[0] * factor, band[1] * factor]
        ys = [y * factor for y in line.ys]
        keyed = label and not any(line.lower_bound)  # the key shows the marker too
        ax.plot(line.xs, ys, "-", color=colour, lw=lw, zorder=2,
                label=line.label if label else None, marker=marker if keyed else None,
                ms=ms)
        normal = [(x, y) for x, y, lb in zip(line.xs, ys, line.lower_bound, strict=True)
                  if not lb]
        bound = [(x, y) for x, y, lb in zip(line.xs, ys, line.lower_bound, strict=True)
                 if lb]
        if normal:
            ax.plot(*zip(*normal, strict=True), marker, color=colour, ms=ms, zorder=3)
        if bound:  # at the sensor's full scale: at least this much
            ax.plot(*zip(*bound, strict=True), "^", color=colour, ms=ms * 1.3, zorder=3,
                    mfc="white", mew=1.6)
        xs_all += line.xs
        ys_all += ys
    return xs_all, ys_all


def _draw_trend(ax: Any, summaries: list[dict[str, Any]], key: str, title: str,
                unit: str, factor: float = 1.0, mark: int | None = None,
                norms: Norms | None = None) -> None:
    """One trend panel for the files: its lines (``trend_lines`` × ``factor``), each
    labelled in the panel's legend, with their healthy bands."""
    if mark is not None:  # the session whose hand paths are shown next to the trends
        ax.axvline(mark + 1, color="0.6", lw=1, ls=":", zorder=0)
    xs, ys = _plot_lines(ax, summaries, key, factor, norms, 1.5, 5, key not in GAME_TRENDS)
    ax.set_title(title, fontsize=10)
    ax.set_ylabel(unit)
    ax.set_xlabel("session")
    _session_axis(ax, xs, summaries, mark)
    ax.ticklabel_format(axis="y", style="sci", scilimits=(-3, 4), useOffset=False)
    ax.grid(True, alpha=0.3)
    if not ys:
        ax.text(0.5, 0.5, "no data", transform=ax.transAxes, ha="center", va="center")
        return
    if key in GAME_TRENDS:
        return  # their colour key is the figure's (``_figure_legend``)
    from matplotlib.lines import Line2D

    handles, labels = ax.get_legend_handles_labels()
    if key == GRIP.key and any(lb for ln in trend_lines(summaries, key)
                               for lb in ln.lower_bound):
        handles.append(Line2D([], [], marker="^", ls="", color=MEASURED_COLOUR, mfc="white"))
        labels.append("≥ sensor's full scale")
    if norms is not None and any(healthy_band(ln, key, norms) is not None
                                 for ln in trend_lines(summaries, key)):
        handles.append(Line2D([], [], ls="--", color=MEASURED_COLOUR, alpha=0.55))
        labels.append("healthy")
    ax.legend(handles, labels, fontsize=7, loc="best", framealpha=0.8)


def _figure_legend(fig: Any, summaries: list[dict[str, Any]], norms: Norms | None,
                   y: float) -> None:
    """The game trends' colour key (task and level) across the figure at height ``y``
    (figure fraction), and the healthy range's look when one is drawn."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    handles, labels = [], []
    for (_, task, level), colour in line_colours(summaries).items():
        handles.append(Line2D([], [], marker="o", color=colour, lw=1.5, ms=5))
        labels.append(line_label(task, level))
    if _any_band(summaries, norms):
        handles.append(Patch(facecolor="0.5", alpha=0.3, edgecolor="0.4", ls="--"))
        labels.append("healthy range (dashed: its edges)")
    if handles:
        fig.legend(handles, labels, loc="center", bbox_to_anchor=(0.5, y),
                   ncol=min(len(handles), 5), fontsize=8, frameon=False)


#: the grip panel's note when the patient has no grip test
NO_GRIP_NOTE = ("Grip strength: no grip test recorded\n(the grip test is the last step "
                "of the workspace calibration)")


def _draw_trends(axes: list[Any], summaries: list[dict[str, Any]],
                 mark: int | None = None, norms: Norms | None = None) -> None:
    """The six trend panels (``TRENDS``) on ``axes``; ``mark``: a session index to mark
    with a dotted vertical line."""
    for ax, (key, title, unit, factor) in zip(axes, TRENDS, strict=True):
        if key == GRIP.key and not has_trend(summaries, key):
            ax.set_axis_off()
            ax.text(0.5, 0.5, NO_GRIP_NOTE, transform=ax.transAxes, ha="center",
                    va="center", fontsize=9, wrap=True)
            continue
        _draw_trend(ax, summaries, key, title, unit, factor, mark, norms)


# -- every measure in one line, against the healthy range -----------------------------------
def norms_words(norms: Norms | None, why: str | None = None) -> str:
    """Where the healthy ranges come from, in one sentence (or why there are none)."""
    if norms is None:
        return f"No healthy ranges: {why or 'no norms file'}."
    src = norms.source
    seeds = src["seeds"]
    seed_words = (f"seeds {seeds[0]}–{seeds[-1]}" if seeds == list(range(seeds[0],
                                                                            seeds[-1] + 1))
                  and len(seeds) > 1 else "seeds " + ", ".join(str(s) for s in seeds))
    return (f"Healthy ranges: the healthy virtual patient, min–max over {len(seeds)} runs "
            f"({seed_words}) at level {src['level']} with "
            f"{display_name('mode', src['assist'])} in "
            f"{duration_note(src['duration_s'])[3:]} sessions; score and successes scaled "
            f"to the session's length ({norms.path.parent.name}/{norms.path.name}, "
            f"{src['date']}).")


def game_measure_lines(group: Mapping[str, Any], robot: str, duration_s: float | None,
                       norms: Norms | None) -> list[str]:
    """Every game measure of one session group (a ``session_groups`` dict, or any dict of
    ``session_values`` with ``task`` and ``level``) in one line each, with the healthy
    range of its task on ``robot`` next to the value (totals scaled to ``duration_s``;
    another level than the norms' says which level the range is for)."""
    out = []
    for m in GAME_MEASURES:
        rng, notes = None, []
        if norms is not None:
            rng = norms.session_range(robot, str(group.get("task")), m.key,
                                      duration_s if m.total else None)
            if rng is not None and m.total:
                notes.append(duration_note(duration_s if duration_s is not None
                                           else norms.duration_s))
            if rng is not None and group.get("level") not in (None, norms.level):
                notes.append(f"at level {norms.level}")
        out.append(measure_line(m.key, group.get(m.key), rng, ", ".join(notes)))
    return out


def workspace_line(volume_m3: float | None, robot: str, norms: Norms | None) -> str:
    rng = None if norms is None else norms.workspace.get(robot)
    return measure_line(WORKSPACE.key, volume_m3, rng, f"on {robot}" if rng else "")


def grip_line(best_n: float | None, full_scale_n: float | None, norms: Norms | None
              ) -> str:
    """The grip strength in one line; a best (the patient's or the healthy one) at the
    sensor's full scale is said "≥ 200 N", a lower bound: "Grip strength ≥ 200 N (the
    sensor's full scale; healthy ≥ 200 N): …"."""
    fs = full_scale_n or GRIP_FULL_SCALE_N
    notes, value_text = [], None
    if best_n is not None and best_n >= fs:
        value_text = f"≥ {fs:.0f} N"
        notes.append("the sensor's full scale")
    rng = None if norms is None else norms.grip
    if rng is not None and rng[0] >= (norms.grip_full_scale_n or fs):
        notes.append(f"healthy ≥ {norms.grip_full_scale_n or fs:.0f} N")
        rng = None
    elif rng is not None:
        notes.append(f"healthy {range_words(GRIP, rng)}")
        rng = None
    return measure_line(GRIP.key, best_n, rng, "; ".join(notes), value_text=value_text)


def _latest(line: TrendLine) -> dict[str, Any]:
    return line.sessions[-1]


def measure_sections(summaries: list[dict[str, Any]], norms: Norms | None
                     ) -> list[tuple[str, list[str]]]:
    """(heading, lines) per part of the report's measures: for each game trend line
    (task and level) its latest point's every measure (``game_measure_lines``), then the
    latest calibration per robot and the latest grip test (or that there is none)."""
    out: list[tuple[str, list[str]]] = []
    for line in trend_lines(summaries, "score"):
        s = _latest(line)
        group = next(g for g in s["groups"] if ("game", g["task"], g["level"]) == line.ident)
        heading = (f"{line.label}: session #{s['index'] + 1} ({s['date']}, {s['robot']}, "
                   f"{display_name('mode', s['assist'] or 'off')})")
        out.append((heading, game_measure_lines(group, s["robot"], s.get("duration_s"),
                                                norms)))
    for line in trend_lines(summaries, WORKSPACE.key):
        s = _latest(line)
        out.append((f"Workspace: session #{s['index'] + 1} ({s['date']}, {s['robot']})",
                    [workspace_line(s[WORKSPACE.key], s["robot"], norms)]))
    grips = trend_lines(summaries, GRIP.key)
    if grips:
        s = _latest(grips[0])
        tries = ", ".join(f"{v:.0f}" for v in s["grip_tries_n"])
        out.append((f"Grip test: session #{s['index'] + 1} ({s['date']}), tries {tries} N",
                    [grip_line(s["grip_best_n"], s["grip_full_scale_n"], norms)]))
    else:
        out.append(("Grip test", [measure_line(GRIP.key, None, value_text="not measured",
                                               note="no grip test recorded")]))
    points = spasticity_points(summaries)
    if points:
        s, t = points[-1]["session"], points[-1]["test"]
        out.append((f"Spasticity (robot-measured): session #{s['index'] + 1} ({s['date']}, "
                    f"{t['robot']}), {t['n_stretches']} stretches",
                    [spasticity_line(t)]))
    return out


def spasticity_line(test: Mapping[str, Any]) -> str:
    """A spasticity test in one line: the reflex threshold and gain with their 95 %
    intervals, or that no reflex was measurable, and the passive resistance."""
    passive = (f"passive resistance {round(test['passive_n'], 1) + 0.0:.1f} N + "
               f"{test['passive_damping_ns_per_m']:.1f} N·s/m × speed")
    if test["reflex"]:
        return (f"Stretch reflex from {test['threshold_m_s']:.3f} m/s (95 % CI "
                f"{test['threshold_lo']:.3f} … {test['threshold_hi']:.3f}), gain "
                f"{test['gain_ns_per_m']:.1f} N·s/m (95 % CI {test['gain_lo']:.1f} … "
                f"{test['gain_hi']:.1f}): the arm resists a stretch faster than the "
                f"threshold by that much more per m/s; {passive}")
    return (f"No measurable stretch reflex (gain {test['gain_ns_per_m']:.1f} N·s/m, 95 % CI "
            f"{test['gain_lo']:.1f} … {test['gain_hi']:.1f}, reaches zero); {passive}")


def spasticity_points(summaries: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The spasticity trend's points: per session with a spasticity test (its latest),
    in session order, ``x`` (the session number), ``session`` (its summary) and ``test``
    (the stored test)."""
    return [{"x": int(s["index"]) + 1, "session": s, "test": s["spasticity"]}
            for s in summaries if s.get("spasticity") is not None]


def draw_spasticity(ax_gain: Any, ax_threshold: Any, summaries: list[dict[str, Any]]
                    ) -> None:
    """The spasticity trend: the reflex gain [N·s/m] and threshold [m/s] per test with
    their 95 % intervals as error bars (a test without a measurable reflex: its gain's
    interval, drawn hollow, and no threshold)."""
    pts = spasticity_points(summaries)
    for ax, key, lo, hi, title, unit in (
            (ax_gain, "gain_ns_per_m", "gain_lo", "gain_hi",
             "Stretch-reflex gain (robot-measured)", "N·s/m"),
            (ax_threshold, "threshold_m_s", "threshold_lo", "threshold_hi",
             "Stretch-reflex velocity threshold (robot-measured)", "m/s")):
        ax.set_title(title, fontsize=10)
        ax.set_ylabel(unit)
        ax.set_xlabel("session")
        ax.grid(True, alpha=0.3)
        shown = [p for p in pts if p["test"][key] is not None]
        for p in shown:
            t = p["test"]
            ax.errorbar([p["x"]], [t[key]], yerr=[[t[key] - t[lo]], [t[hi] - t[key]]],
                        fmt="o", color=MEASURED_COLOUR, capsize=3,
                        mfc=MEASURED_COLOUR if t["reflex"] else "white")
        if len(shown) > 1:
            ax.plot([p["x"] for p in shown], [p["test"][key] for p in shown],
                    color=MEASURED_COLOUR, lw=1, zorder=0)
        if not shown:
            ax.text(0.5, 0.5, "no measurable reflex" if pts else "no data",
                    transform=ax.transAxes, ha="center", va="center")
        xs = [p["x"] for p in pts] or [1]
        ax.set_xlim(min(xs) - 0.5, max(xs) + 0.5)
        ax.set_xticks(sorted(set(xs)))
        ax.set_ylim(bottom=0.0)


def _session_words(s: dict[str, Any]) -> str:
    """"#n (task, date)" and, for a session that is no trend point, why."""
    out = f"#{s['index'] + 1} ({s['label']}, {s['date']}"
    if s["end"] != "completed":
        out += f", {display_name('end', s['end'])}"
    return out + ")"


def _draw_paths(ax_xy: Any, ax_yz: Any, records: Records,
                latest: dict[str, Any] | None, which: str = "latest session") -> None:
    """The hand paths (x-y and y-z projections, one line per trial; failed trials
    dashed) of the session summarised by ``latest`` (None: no session), titled
    "``which`` #n (task, date)"."""
    for ax, (la, lb) in ((ax_xy, ("x [m]", "y [m]")), (ax_yz, ("y [m]", "z [m]"))):
        ax.set_xlabel(la)
        ax.set_ylabel(lb)
        ax.grid(True, alpha=0.3)
        ax.set_aspect("equal", adjustable="datalim")
    title = which if latest is None else f"{which} {_session_words(latest)}"
    ax_xy.set_title(f"Hand paths x-y, {title}", fontsize=9)
    ax_yz.set_title(f"Hand paths y-z, {title}", fontsize=9)
    drawn = 0
    for t, p in _session_paths(records, latest):
        style = "-" if t["success"] else "--"
        ax_xy.plot(p[:, 1], p[:, 2], style, lw=1, label=f"trial {t['index']}")
        ax_yz.plot(p[:, 2], p[:, 3], style, lw=1)
        drawn += 1
    if drawn == 0:
        for ax in (ax_xy, ax_yz):
            ax.text(0.5, 0.5, "no hand-path samples", transform=ax.transAxes,
                    ha="center", va="center")
    elif drawn <= 12:
        ax_xy.legend(fontsize=6, loc="best")


def _session_paths(records: Records, session: dict[str, Any] | None
                   ) -> list[tuple[dict[str, Any], np.ndarray]]:
    """(trial, samples (n, 4: t, x, y, z)) of the session's trials that have samples."""
    if session is None:
        return []
    out = []
    for t in records.trials_for(session["session_id"]):
        p = records.samples_for(session["session_id"], t["index"])
        if len(p):
            out.append((t, p))
    return out


def _stops_words(stops: dict[str, int]) -> str:
    return ", ".join(display_name("stop", k) + (f" ×{n}" if n > 1 else "")
                     for k, n in stops.items()) or "none"


#: the session table's columns
TABLE_COLUMNS = ("#", "date (UTC)", "task", "robot help", "trials", "successes", "score",
                 "ended", "device stops", "in trends")


def trends_words(s: dict[str, Any]) -> str:
    """Which trends a session is in, in plain words: "yes" (a game trend point),
    "workspace", "grip", "workspace, grip" (a measurement), or "no"."""
    parts = ["yes"] if counts_in_trends(s) else []
    if (_finite(s.get(WORKSPACE.key)) or 0.0) > 0.0:
        parts.append("workspace")
    if s.get(GRIP.key) is not None:
        parts.append("grip")
    return ", ".join(parts) or "no"


def table_rows(summaries: list[dict[str, Any]]) -> list[list[str]]:
    """The session table's rows (``TABLE_COLUMNS``), one per session, in plain words."""
    def num(s: dict[str, Any], key: str) -> str:
        return str(s[key]) if s["mode"] not in NON_TREND_MODES or s["trials"] else "–"

    return [[str(s["index"] + 1), s["date"], s["label"],
             display_name("mode", s["assist"]) if s["assist"] else "–", num(s, "trials"),
             num(s, "successes"), num(s, "score"), display_name("end", s["end"]),
             _stops_words(s["stops"]), trends_words(s)]
            for s in summaries]


#: the note under the session table
TABLE_NOTE = ("Game trends plot completed game sessions only, one line per task and level "
              "(L1 = level 1); passive-motion sessions and sessions that ended early, were "
              "interrupted or never ended are listed here but not plotted. The workspace "
              "and grip trends plot the calibrations and grip tests.")


def _draw_table(ax: Any, summaries: list[dict[str, Any]]) -> None:
    ax.set_axis_off()
    note = textwrap.fill(TABLE_NOTE, 110)
    ax.set_title("Sessions", fontsize=11, pad=8 + 9.5 * (note.count("\n") + 1))
    ax.text(0.5, 1.0, note, transform=ax.transAxes, ha="center", va="bottom", fontsize=7)
    table = ax.table(cellText=table_rows(summaries), colLabels=TABLE_COLUMNS,
                     loc="upper center", cellLoc="center")
    table.auto_set_font_size(False)
    table.set_fontsize(7)
    table.auto_set_column_width(list(range(len(TABLE_COLUMNS))))
    table.scale(1.0, 1.3)


def _header(patient: dict[str, Any], summaries: list[dict[str, Any]]) -> str:
    name = f" ({patient['display_name']})" if patient.get("display_name") else ""
    head = f"Progress report: patient {patient['id']}{name}"
    if not summaries:
        return head + "\nNo sessions recorded for this patient."
    return (head + f"\n{len(summaries)} session(s), {summaries[0]['date']} to "
            f"{summaries[-1]['date']} (UTC)")


def _below_title(fig: Any) -> float:
    """Half-way between the figure's title and its highest panel (figure fraction)."""
    renderer = fig.canvas.get_renderer()
    title = fig.get_suptitle() and fig._suptitle.get_window_extent(renderer)
    top = max(ax.get_tightbbox(renderer).y1 for ax in fig.axes) / fig.bbox.height
    if not title:
        return top + 0.01
    return 0.5 * (title.y0 / fig.bbox.height + top)


def _latest_with_paths(records: Records, summaries: list[dict[str, Any]]
                       ) -> dict[str, Any] | None:
    """The latest session with hand-path samples (a calibration has none), else the
    latest session; None without sessions."""
    for s in reversed(summaries):
        if s["trials"] and _session_paths(records, s):
            return s
    return summaries[-1] if summaries else None


def _check_db(db_path: str | Path) -> None:
    if not Path(db_path).exists():  # Records would create an empty database
        raise ValueError(f"no records database at {str(db_path)!r}")


def _load(records: Records, patient_id: str
          ) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """(patient, session summaries); an unknown patient is a ``ValueError``."""
    try:
        patient = records.get_patient(patient_id)
    except LookupError as e:
        raise ValueError(f"unknown patient {patient_id!r}") from e
    return patient, session_summaries(records, patient_id)


#: the measures' text in the files: characters per line, and lines per A4 page
_MEASURE_WRAP = 118
_MEASURE_LINES_PER_PAGE = 58


def measure_text_lines(summaries: list[dict[str, Any]], norms: Norms | None,
                       why: str | None = None, wrap: int = _MEASURE_WRAP
                       ) -> list[tuple[str, str]]:
    """The measures' text as (line, style: "head" / "line" / "note"), wrapped at ``wrap``
    characters (a wrapped line goes on indented)."""
    out: list[tuple[str, str]] = [(s, "note") for s in
                                  textwrap.wrap(norms_words(norms, why), wrap)]
    for heading, lines in measure_sections(summaries, norms):
        out.append(("", "note"))
        out.append((heading, "head"))
        for ln in lines:
            for k, part in enumerate(textwrap.wrap(ln, wrap, subsequent_indent="    ")):
                out.append((("  " if k == 0 else "") + part, "line"))
    return out


def _pages(lines: list[tuple[str, str]], per_page: int) -> list[list[tuple[str, str]]]:
    """The measures' lines cut into pages of at most ``per_page`` lines, between
    sections (a blank line before a heading), never inside one that fits on a page."""
    sections: list[list[tuple[str, str]]] = [[]]
    for i, item in enumerate(lines):
        if item == ("", "note") and i + 1 < len(lines) and lines[i + 1][1] == "head":
            sections.append([])
        sections[-1].append(item)
    pages: list[list[tuple[str, str]]] = [[]]
    for sec in sections:
        if pages[-1] and len(pages[-1]) + len(sec) > per_page:
            pages.append([])
            if sec and sec[0] == ("", "note"):  # no blank line at a page's top
                sec = sec[1:]
        for item in sec:  # a section longer than a page goes on over the next
            if len(pages[-1]) >= per_page:
                pages.append([])
            pages[-1].append(item)
    return [p for p in pages if p]


def _draw_text_lines(fig: Any, lines: list[tuple[str, str]], top: float, bottom: float,
                     fontsize: float = 8.5) -> None:
    """Lines of text from ``top`` to ``bottom`` (figure fractions), evenly spaced."""
    if not lines:
        return
    step = (top - bottom) / max(len(lines), 1)
    for i, (text, style) in enumerate(lines):
        if not text:
            continue
        fig.text(0.06, top - (i + 0.5) * step, text, ha="left", va="center",
                 fontsize=fontsize + (0.5 if style == "head" else 0.0),
                 fontweight="bold" if style == "head" else "normal",
                 color="0.3" if style == "note" else "black", family="DejaVu Sans")


def build_report(db_path: str | Path, patient_id: str, out_path: str | Path,
                 norms_path: str | Path | None = None) -> Path:
    """Write the progress report of ``patient_id`` from the records at ``db_path`` to
    ``out_path`` (``.pdf``: several pages; ``.png``: one tall figure) and return its path.
    The healthy ranges come from ``norms_path`` (default ``therapy.norms``'s file; a
    missing or refused file leaves them out and the report says why). A bad suffix or an
    unknown patient is a ``ValueError`` (nothing is written); a patient without sessions
    gets a report that says so."""
    out = _check_out_path(out_path)
    _check_db(db_path)
    norms, why = default_norms(norms_path)
    with Records(db_path, readonly_ok=True) as records:  # a report only reads
        patient, summaries = _load(records, patient_id)

        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from matplotlib.backends.backend_pdf import PdfPages

        header = _header(patient, summaries)
        latest = _latest_with_paths(records, summaries)
        out.parent.mkdir(parents=True, exist_ok=True)
        if not summaries:
            fig = plt.figure(figsize=(8.27, 4.0))
            fig.text(0.5, 0.6, header, ha="center", va="center", fontsize=13)
            fig.savefig(out, format=out.suffix.lower()[1:])
            plt.close(fig)
            return out
        n_rows = max(1, len(summaries))
        trends_title = textwrap.fill(
            "Trends: the completed game sessions, one line per task and level (L1 = "
            "level 1); the workspace from the calibrations, the grip from the grip tests",
            90)
        measures = measure_text_lines(summaries, norms, why)
        if out.suffix.lower() == ".pdf":
            with PdfPages(out) as pdf:
                fig, axs = plt.subplots(3, 2, figsize=(8.27, 11.69))
                fig.suptitle(f"{header}\n{trends_title}", fontsize=11)
                _draw_trends(list(axs.flat), summaries, norms=norms)
                fig.tight_layout(rect=(0, 0, 1, 0.91))
                _figure_legend(fig, summaries, norms, _below_title(fig))
                pdf.savefig(fig)
                plt.close(fig)

                for k, chunk in enumerate(_pages(measures, _MEASURE_LINES_PER_PAGE)):
                    fig = plt.figure(figsize=(8.27, 11.69))
                    fig.suptitle(f"{header}\nThe latest values, each against the healthy "
                                 f"range" + (" (continued)" if k else ""), fontsize=11)
                    _draw_text_lines(fig, chunk, 0.92, 0.92 - 0.0148 * len(chunk))
                    pdf.savefig(fig)
                    plt.close(fig)

                if spasticity_points(summaries):
                    fig, axs = plt.subplots(2, 1, figsize=(8.27, 11.69))
                    fig.suptitle(f"{header}\nSpasticity measured by the robot: "
                                 f"constant-velocity stretches, 95 % intervals", fontsize=11)
                    draw_spasticity(axs[0], axs[1], summaries)
                    fig.tight_layout(rect=(0, 0, 1, 0.93))
                    pdf.savefig(fig)
                    plt.close(fig)

                fig, axs = plt.subplots(2, 1, figsize=(8.27, 11.69))
                fig.suptitle(header, fontsize=11)
                _draw_paths(axs[0], axs[1], records, latest, "session")
                fig.tight_layout(rect=(0, 0, 1, 0.94))
                pdf.savefig(fig)
                plt.close(fig)

                table_h = max(3.0, 2.2 + 0.3 * n_rows)
                fig, ax = plt.subplots(figsize=(8.27, table_h))
                fig.subplots_adjust(top=1.0 - 1.5 / table_h, bottom=0.02)
                fig.suptitle(header, fontsize=11)
                _draw_table(ax, summaries)
                pdf.savefig(fig)
                plt.close(fig)
                info = pdf.infodict()
                info["Title"] = f"Progress report {patient['id']}"
        else:
            table_h = max(2.5, 1.3 + 0.3 * n_rows)
            text_h = 0.2 * len(measures) + 0.4
            spast_h = 3.0 if spasticity_points(summaries) else 0.0
            fig = plt.figure(figsize=(10, 16 + text_h + table_h + spast_h))
            grid = fig.add_gridspec(7, 2, height_ratios=(3, 3, 3, spast_h or 1e-6, text_h,
                                                         4.5, table_h))
            trend_axes = [fig.add_subplot(grid[r, c]) for r in range(3) for c in range(2)]
            _draw_trends(trend_axes, summaries, norms=norms)
            if spast_h:
                draw_spasticity(fig.add_subplot(grid[3, 0]), fig.add_subplot(grid[3, 1]),
                                summaries)
            text_ax = fig.add_subplot(grid[4, :])
            text_ax.set_axis_off()
            step = 1.0 / max(1, len(measures))
            for i, (text, style) in enumerate(measures):
                if text:
                    text_ax.text(0.0, 1.0 - (i + 0.5) * step, text, ha="left",
                                 va="center", transform=text_ax.transAxes,
                                 fontsize=9.5 if style == "head" else 9,
                                 fontweight="bold" if style == "head" else "normal",
                                 color="0.3" if style == "note" else "black")
            text_ax.set_title("The latest values, each against the healthy range",
                              fontsize=10)
            _draw_paths(fig.add_subplot(grid[5, 0]), fig.add_subplot(grid[5, 1]),
                        records, latest, "session")
            _draw_table(fig.add_subplot(grid[6, :]), summaries)
            fig.suptitle(f"{header}\n{trends_title}", fontsize=12)
            fig.tight_layout(rect=(0, 0, 1, 1.0 - 1.1 / fig.get_figheight()))
            _figure_legend(fig, summaries, norms, _below_title(fig))
            fig.savefig(out, dpi=80)
            plt.close(fig)
    return out


#: report_image: the smallest image it draws [px]
IMAGE_MIN_PX = 200
#: the window's image: no text smaller than this [px] (font size in px = points × dpi / 72)
IMAGE_MIN_TEXT_PX = 14.0
#: its text sizes [px] at scale 1: tick labels and notes, panel titles, the header. The
#: scale is 1 up to IMAGE_SCALE_PX and grows with larger images, up to IMAGE_MAX_SCALE;
#: text never shrinks: a smaller image shows fewer panels
IMAGE_FONT_PX: dict[str, float] = {"tick": 15.0, "title": 16.0, "head": 18.0}
IMAGE_SCALE_PX = (1240, 530)
IMAGE_MAX_SCALE = 1.5
#: its dpi at scale 1 (line widths and tick lengths are in points: they scale with it)
IMAGE_DPI = 96.0
#: the smallest data area of a panel [px at scale 1] (a smaller one means fewer panels),
#: and the room around it [px at scale 1]: left (tick labels), right (half a tick label)
IMAGE_MIN_PANEL_PX = (150.0, 68.0)
_PANEL_LEFT_PX, _PANEL_RIGHT_PX, _PAD_PX = 60.0, 18.0, 6.0


def _check_size(size_px: Any) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in size_px)
        ok = (w, h) == tuple(size_px)
    except (TypeError, ValueError):
        ok = False
    if not ok or w < IMAGE_MIN_PX or h < IMAGE_MIN_PX:
        raise ValueError(f"size_px must be two whole numbers of pixels (width, height), "
                         f"each at least {IMAGE_MIN_PX}, got {size_px!r}")
    return w, h


def _pick_session(summaries: list[dict[str, Any]], patient_id: str,
                  session_id: int | None) -> dict[str, Any] | None:
    if session_id is None:
        return summaries[-1] if summaries else None
    for s in summaries:
        if s["session_id"] == session_id:
            return s
    raise ValueError(f"session {session_id!r} is not a session of patient {patient_id!r}; "
                     f"its sessions: {[s['session_id'] for s in summaries] or 'none'}")


def image_scale(size_px: tuple[int, int]) -> float:
    """The window image's scale at ``size_px``: 1 up to ``IMAGE_SCALE_PX``, then with the
    image, at most ``IMAGE_MAX_SCALE``."""
    w, h = size_px
    return min(IMAGE_MAX_SCALE, max(1.0, min(w / IMAGE_SCALE_PX[0], h / IMAGE_SCALE_PX[1])))


def _plural(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")


def _header_lines(patient: dict[str, Any], summaries: list[dict[str, Any]],
                  session: dict[str, Any] | None, has_paths: bool,
                  norms: Norms | None = None) -> list[list[str]]:
    """The image's header: per line, its wordings from the longest to the shortest (the
    shortest is cut to fit, so it starts with what matters most). With one game trend
    line its label is said here (more lines get a colour key: ``image_legend``)."""
    pid = str(patient["id"])
    shown = patient.get("display_name")
    name = f" ({shown})" if shown and shown != pid else ""
    if not summaries:
        return [[f"Progress report: patient {pid}{name}", f"Patient {pid}{name}"],
                ["No sessions recorded for this patient.", "No sessions recorded.",
                 "No sessions."]]
    n = len(summaries)
    d0, d1 = summaries[0]["date"][:10], summaries[-1]["date"][:10]
    dates = d0 if d0 == d1 else f"{d0} to {d1}"
    lines = [[f"Progress report: patient {pid}{name} · {_plural(n, 'session')}, {dates}",
              f"Patient {pid}{name} · {_plural(n, 'session')}, {dates}",
              f"Patient {pid}{name} · {_plural(n, 'session')}", f"Patient {pid}{name}"]]
    k = sum(counts_in_trends(s) for s in summaries)
    colours = line_colours(summaries)
    if k and len(colours) == 1:
        (_, task, level), = colours
        label = line_label(task, level)
        shaded = "; dashed: healthy range" if _any_band(summaries, norms) else ""
        lines.append([f"Trends of {label}: the {_plural(k, 'completed game session')} of "
                      f"{n}, by session number{shaded}",
                      f"Trends of {label}: {_plural(k, 'completed game session')} of {n}"
                      f"{shaded}",
                      f"Trends of {label}: {_plural(k, 'completed game session')} of {n}",
                      f"{label}: {k} of {n} sessions", f"{label}: {k} of {n}"])
    elif k:
        lines.append([f"Trends: the {_plural(k, 'completed game session')} of {n}, one "
                      f"line per task and level, by session number",
                      f"Trends: the {_plural(k, 'completed game session')} of {n}, "
                      f"by session number",
                      f"Trends: {_plural(k, 'completed game session')} of {n}",
                      f"Trends: {k} of {n} sessions", f"Trends: {k} of {n}"])
    else:
        lines.append(["Trends: no completed game session yet",
                      "No completed game session yet", "No trends yet"])
    if session is not None:
        num = f"#{session['index'] + 1}"
        why = ""
        if not counts_in_trends(session):
            why = display_name("end", session["end"]) if session["end"] != "completed" \
                else display_name("mode", session["mode"])
        task, date = session["label"], session["date"]
        if why == task:  # a calibration or passive session says so by its name
            why = ""
        if has_paths:
            tail = "" if counts_in_trends(session) else \
                f"; {why}, not in the trends" if why else "; not in the trends"
            short = f", {why}" if why else ""
            lines.append([f"Hand paths of session {num} ({task}, {date}{tail}), dotted in "
                          f"the trends; dashed: failed tries",
                          f"Hand paths of session {num} ({task}, {date}{tail})",
                          f"Hand paths: session {num} ({task}{short})",
                          f"Paths: {num} ({task}{short})", f"Paths: {num}{short}"])
        else:
            tail = f", {why}" if why else ""
            lines.append([f"Session {num} ({task}, {date}{tail}): no hand paths recorded",
                          f"Session {num} ({task}{tail}): no hand paths",
                          f"{num}{tail}: no hand paths"])
    return lines


def _fit_text(text: Any, renderer: Any, wordings: list[str], max_px: float) -> None:
    """Set ``text`` (a matplotlib ``Text``) to the longest of ``wordings`` that is at most
    ``max_px`` wide, else to the shortest cut with "…"."""
    for s in wordings:
        text.set_text(s)
        if text.get_window_extent(renderer).width <= max_px:
            return
    s = wordings[-1]
    lo, hi = 0, len(s)  # the longest prefix that fits with the ellipsis
    while lo < hi:
        mid = (lo + hi + 1) // 2
        text.set_text(s[:mid].rstrip() + "…")
        if text.get_window_extent(renderer).width <= max_px:
            lo = mid
        else:
            hi = mid - 1
    text.set_text(s[:lo].rstrip() + "…")


def _draw_header(fig: Any, renderer: Any, lines: list[list[str]], w: int, h: int,
                 s: float, pt: float, legend: list[tuple[str, str]] | None = None,
                 legend_pt: float | None = None) -> float:
    """The header lines at the top left, each fitted to the width (a trends line and a
    session line share one line when both fit), then the colour key of the trend lines
    (``legend``: (words, colour), at most ``LEGEND_ROWS`` rows; what does not fit is
    "+n more"); returns its height [px]."""
    pad = _PAD_PX * s
    max_w = w - 2 * pad
    if len(lines) == 3:  # try the trends and session lines on one line
        probe = fig.text(0, 0, "", fontsize=pt)
        joined = [f"{a}   ·   {b}" for a in lines[1][:2] for b in lines[2][:2]]
        for j in joined:
            probe.set_text(j)
            if probe.get_window_extent(renderer).width <= max_w:
                lines = [lines[0], [j]]
                break
        probe.remove()
    line_px = 1.3 * IMAGE_FONT_PX["head"] * s
    for i, wordings in enumerate(lines):
        t = fig.text(pad / w, 1.0 - (pad + i * line_px) / h, "", fontsize=pt, ha="left",
                     va="top", fontweight="bold" if i == 0 else "normal")
        _fit_text(t, renderer, wordings, max_w)
    height = pad + len(lines) * line_px
    if legend:
        height += _draw_legend(fig, renderer, legend, w, h, height, s,
                               legend_pt if legend_pt is not None else pt)
    return height + 0.25 * line_px


#: the image's colour key: at most this many rows
LEGEND_ROWS = 2


def _draw_legend(fig: Any, renderer: Any, entries: list[tuple[str, str]], w: int, h: int,
                 top_px: float, s: float, pt: float) -> float:
    """The entries left to right in rows from ``top_px`` below the top; returns the
    rows' height [px]."""
    pad = _PAD_PX * s
    max_w = w - 2 * pad
    row_px = 1.3 * IMAGE_FONT_PX["tick"] * s
    gap = 1.2 * IMAGE_FONT_PX["tick"] * s

    def put(t: Any, x: float, row: int) -> None:
        t.set_position(((pad + x) / w, 1.0 - (top_px + row * row_px) / h))

    placed: list[tuple[Any, float, int, float]] = []  # (text, x, row, width)
    x, row, overflow = 0.0, 0, False
    for words, colour in entries:
        t = fig.text(0, 0, words, fontsize=pt, ha="left", va="top", color=colour)
        tw = t.get_window_extent(renderer).width
        if x > 0 and x + tw > max_w:
            row, x = row + 1, 0.0
        if row >= LEGEND_ROWS or tw > max_w:
            t.remove()
            overflow = True
            break
        put(t, x, row)
        placed.append((t, x, row, tw))
        x += tw + gap
    if overflow:  # the last row ends with "+n more", dropping entries to make room
        more = fig.text(0, 0, "", fontsize=pt, ha="left", va="top", color="0.35")
        while True:
            more.set_text(f"+{len(entries) - len(placed)} more")
            mw = more.get_window_extent(renderer).width
            x_end, r = (placed[-1][1] + placed[-1][3] + gap, placed[-1][2]) if placed \
                else (0.0, 0)
            if not placed or x_end + mw <= max_w:
                put(more, x_end if placed else 0.0, r)
                break
            placed.pop()[0].remove()
    rows = 1 + max((r for _, _, r, _ in placed), default=0)
    return rows * row_px


def _panel_room(s: float) -> tuple[float, float, float, float]:
    """Room around a panel's data area [px]: left, right, bottom (ticks and their
    labels), top (the title)."""
    tick, title = IMAGE_FONT_PX["tick"], IMAGE_FONT_PX["title"]
    return (_PANEL_LEFT_PX * s, _PANEL_RIGHT_PX * s, (9.5 + 1.25 * tick + 3.0) * s,
            (1.25 * title + 8.0 + 3.0) * s)


def _split(n: int, n_trends: int, n_paths: int) -> tuple[int, int]:
    """(trend panels, path panels) of ``n`` panels: one panel is a trend, up to five
    share them with one path view, six and more show both path views."""
    p = min(n_paths, 0 if n == 1 else 1 if n < 6 else 2)
    t = min(n_trends, n - p)
    return t, min(n_paths, n - t)


def _place(rows: int, cols: int, t: int, p: int
           ) -> tuple[list[tuple[int, int]], list[tuple[int, int]]] | None:
    """(trend cells, path cells) as (row, column): the paths down the last column of a
    wide grid, at the end of the last row of another, the trends in reading order in the other
    cells; None if a row or column would stay empty or the panels do not fit."""
    if cols > rows:
        path_line = [(r, cols - 1) for r in range(rows)]
        paths = path_line[:p]
    else:  # at the end of the last row
        path_line = [(rows - 1, c) for c in range(cols)]
        paths = path_line[len(path_line) - p:]
    if p > len(path_line):
        return None
    trends = [(r, c) for r in range(rows) for c in range(cols) if (r, c) not in paths][:t]
    if len(trends) < t:
        return None
    used = set(paths) | set(trends)
    if {r for r, _ in used} != set(range(rows)) or {c for _, c in used} != set(range(cols)):
        return None
    return trends, paths


def image_layout(size_px: tuple[int, int], header_px: float, n_trends: int, n_paths: int
                 ) -> tuple[list[tuple[float, float, float, float]],
                            list[tuple[float, float, float, float]]]:
    """Where the window image's panels go: (trend data areas, path data areas), each
    (x, y, width, height) in pixels from the bottom left. The grid (up to 4 × 5) holds
    the most panels whose data areas are at least ``IMAGE_MIN_PANEL_PX`` (scaled), with
    the fewest empty cells and data areas closest to 1.6 : 1; if none fits, one panel."""
    w, h = size_px
    s = image_scale(size_px)
    left, right, bottom, top = _panel_room(s)
    pad = _PAD_PX * s
    min_w, min_h = (v * s for v in IMAGE_MIN_PANEL_PX)
    best: tuple[Any, ...] | None = None
    for rows in range(1, 5):
        for cols in range(1, 6):
            n = min(rows * cols, n_trends + n_paths)
            if n == 0:
                continue
            t, p = _split(n, n_trends, n_paths)
            cells = _place(rows, cols, t, p)
            if cells is None:
                continue
            cw, ch = (w - 2 * pad) / cols, (h - header_px - pad) / rows
            dw, dh = cw - left - right, ch - bottom - top
            fits = dw >= min_w and dh >= min_h
            shape = -abs(math.log(max(dw, 1.0) / max(dh, 1.0) / 1.6))
            key = (fits, n if fits else -rows * cols, n - rows * cols, shape)
            if best is None or key > best[0]:
                best = (key, cells, cw, ch, dw, dh)
    if best is None:  # nothing to draw
        return [], []
    _, (trend_cells, path_cells), cw, ch, dw, dh = best

    def area(r: int, c: int) -> tuple[float, float, float, float]:
        return (pad + c * cw + left, h - header_px - (r + 1) * ch + bottom,
                max(1.0, dw), max(1.0, dh))

    return [area(*rc) for rc in trend_cells], [area(*rc) for rc in path_cells]


def _ylim(ys: list[float]) -> tuple[float, float]:
    """y limits around the values: at least 10 % of their size apart, and a margin."""
    lo, hi = min(ys), max(ys)
    least = max(0.1 * max(abs(lo), abs(hi)), 1e-9)
    if hi - lo < least:
        mid = 0.5 * (lo + hi)
        lo, hi = mid - 0.5 * least, mid + 0.5 * least
    m = 0.1 * (hi - lo)
    return lo - m, hi + m


def _style_axes(ax: Any, pt: float, data_px: tuple[float, float], x_chars: float,
                tick_px: float) -> int:
    """Tick labels at ``pt`` and no more y ticks than fit (2.5 label heights apart);
    returns how many x intervals fit with ``x_chars`` characters per x label."""
    from matplotlib.ticker import MaxNLocator, ScalarFormatter

    dw, dh = data_px
    ny = max(1, min(5, int(dh // (2.5 * tick_px))))
    # steps without 2.5: tick labels need no more decimals than the data (room at left)
    ax.yaxis.set_major_locator(MaxNLocator(nbins=ny, min_n_ticks=2, steps=[1, 2, 5, 10]))
    fmt = ScalarFormatter(useOffset=False)
    fmt.set_scientific(False)
    ax.yaxis.set_major_formatter(fmt)
    ax.tick_params(labelsize=pt, length=3.5, pad=3.5)
    ax.grid(True, alpha=0.3)
    # fixed positions of the (empty) axis labels and, below, of the titles: matplotlib
    # would otherwise measure every tick label to place them (a third of the time)
    ax.xaxis.set_label_coords(0.5, 0.0)
    ax.yaxis.set_label_coords(0.0, 0.5)
    return max(1, min(8, int(dw // ((x_chars + 2) * 0.65 * tick_px))))


def _image_titles(key: str, summaries: list[dict[str, Any]]) -> list[str]:
    """A trend panel's title wordings in the image, longest first."""
    base = IMAGE_TITLES[key]
    if key == WORKSPACE.key:
        robots = [ln.label for ln in trend_lines(summaries, key)]
        if len(robots) == 1:
            return [f"{base}, {robots[0]}", base]
        return [f"{base}: {', '.join(robots)}", base]
    if key == GRIP.key and any(lb for ln in trend_lines(summaries, key)
                               for lb in ln.lower_bound):
        return [f"{base}, ▲ ≥ full scale", f"{base}, ▲ ≥ {GRIP_FULL_SCALE_N:.0f}", base]
    return [base]


def _image_trend(ax: Any, summaries: list[dict[str, Any]], key: str,
                 mark: int | None, pts: dict[str, float], data_px: tuple[float, float],
                 tick_px: float, norms: Norms | None, renderer: Any, title_px: float
                 ) -> None:
    factor = next(f for k, _, _, f in TRENDS if k == key)
    nx = _style_axes(ax, pts["tick"], data_px, 2, tick_px)
    if mark is not None:
        ax.axvline(mark + 1, color="0.45", lw=1.5, ls=":", zorder=0)
    bands: list[float] = []
    xs, ys = _plot_lines(ax, summaries, key, factor, norms, 2, 6, False, bands)
    title = ax.set_title("", fontsize=pts["title"], pad=6, y=1.0)
    _fit_text(title, renderer, _image_titles(key, summaries), title_px)
    _session_axis(ax, xs, summaries, mark, nbins=nx)
    if ys:  # the healthy ranges in view: the patient's values are read against them
        ax.set_ylim(*_ylim(ys + bands))
    else:
        ax.set_yticks([])
        ax.text(0.5, 0.5, "no data", transform=ax.transAxes, ha="center", va="center",
                fontsize=pts["tick"])


def image_legend(summaries: list[dict[str, Any]], norms: Norms | None
                 ) -> list[tuple[str, str]]:
    """The image's colour key: (words, colour) of each game trend line, and the healthy
    range's shade when one is drawn."""
    colours = line_colours(summaries)
    if len(colours) < 2:  # one line: the header says which (``_header_lines``)
        return []
    out = []
    for ident, colour in colours.items():
        _, task, level = ident
        out.append((f"● {line_label(task, level)}", colour))
    if _any_band(summaries, norms):
        out.append(("- - healthy range", "0.55"))
    return out


def _any_band(summaries: list[dict[str, Any]], norms: Norms | None) -> bool:
    return norms is not None and any(healthy_band(ln, k, norms) is not None
                                     for k in GAME_TRENDS
                                     for ln in trend_lines(summaries, k))


def _image_paths(ax: Any, which: str, paths: list[tuple[dict[str, Any], np.ndarray]],
                 pts: dict[str, float], data_px: tuple[float, float],
                 tick_px: float) -> None:
    from matplotlib.ticker import MaxNLocator

    a, b = (1, 2) if which == "x-y" else (2, 3)
    nx = _style_axes(ax, pts["tick"], data_px, 3, tick_px)
    ax.xaxis.set_major_locator(MaxNLocator(nbins=nx, min_n_ticks=2))
    for t, p in paths:
        ax.plot(100.0 * p[:, a], 100.0 * p[:, b], "-" if t["success"] else "--", lw=1.5)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(f"Hand paths {which} (cm)", fontsize=pts["title"], pad=6, y=1.0)


def summary_figure(records: Records, patient: dict[str, Any],
                   summaries: list[dict[str, Any]], session: dict[str, Any] | None,
                   size_px: tuple[int, int], norms: Norms | None | bool = True) -> Any:
    """The window's one-screen summary as a matplotlib ``Figure`` of ``size_px`` pixels
    on its own ``FigureCanvasAgg`` (not drawn yet): a header (patient, which sessions
    the trends show, the session whose hand paths are shown, the colour key of the task
    and level lines), the trend panels that have data (score first), each line with its
    healthy range shaded behind it (``norms``: True loads ``therapy.norms``'s file,
    None draws none), and the hand paths of ``session`` (marked on the trends with a
    dotted line), as many as ``image_layout`` fits with text of ``IMAGE_FONT_PX``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if norms is True:
        norms = default_norms()[0]
    elif norms is False:
        norms = None
    w, h = size_px
    s = image_scale(size_px)
    dpi = IMAGE_DPI * s
    fig = Figure(figsize=(w / dpi, h / dpi), dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    renderer = canvas.get_renderer()
    px_to_pt = 72.0 / dpi
    pts = {k: v * s * px_to_pt for k, v in IMAGE_FONT_PX.items()}
    tick_px = IMAGE_FONT_PX["tick"] * s
    paths = _session_paths(records, session)
    header_px = _draw_header(fig, renderer, _header_lines(patient, summaries, session,
                                                          bool(paths), norms),
                             w, h, s, pts["head"],
                             image_legend(summaries, norms), pts["tick"])
    if not summaries:
        return fig
    keys = [k for k, *_ in TRENDS if k == "score" or has_trend(summaries, k)]
    trend_areas, path_areas = image_layout(size_px, header_px, len(keys),
                                           2 if paths else 0)
    mark = None if session is None else session["index"]
    title_room = 2 * _PANEL_RIGHT_PX * s
    for key, (x, y, dw, dh) in zip(keys, trend_areas, strict=False):
        ax = fig.add_axes((x / w, y / h, dw / w, dh / h))
        _image_trend(ax, summaries, key, mark, pts, (dw, dh), tick_px, norms, renderer,
                     dw + title_room)
    for which, (x, y, dw, dh) in zip(("x-y", "y-z"), path_areas, strict=False):
        ax = fig.add_axes((x / w, y / h, dw / w, dh / h))
        _image_paths(ax, which, paths, pts, (dw, dh), tick_px)
    return fig


def report_image(db_path: str | Path, patient_id: str, size_px: tuple[int, int],
                 session_id: int | None = None) -> np.ndarray:
    """The one-screen summary of ``patient_id`` (``summary_figure``: trends over the
    completed game sessions and the hand paths of ``session_id``, default the latest
    session with hand paths, else the latest) drawn off-screen with matplotlib's Agg
    canvas at ``size_px`` = (width, height) pixels: an RGB ``uint8`` array of shape
    (height, width, 3). A missing database, an unknown patient, a session that is not
    the patient's, or a size under ``IMAGE_MIN_PX`` is a ``ValueError``; a patient
    without sessions gets an image that says so."""
    w, h = _check_size(size_px)
    _check_db(db_path)
    with Records(db_path, readonly_ok=True) as records:  # a report only reads
        patient, summaries = _load(records, patient_id)
        session = (_latest_with_paths(records, summaries) if session_id is None
                   else _pick_session(summaries, patient_id, session_id))
        fig = summary_figure(records, patient, summaries, session, (w, h))
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())
    out = np.full((h, w, 3), 255, dtype=np.uint8)  # exact size even if Agg rounds
    ch, cw = min(h, rgba.shape[0]), min(w, rgba.shape[1])
    out[:ch, :cw] = rgba[:ch, :cw, :3]
    return out

"""Progress reports for one patient (issue 5, "Reports").

``build_report(db_path, patient_id, out_path)`` reads the patient's sessions from
``therapy.records`` and draws, with matplotlib:

* trends over sessions (x = session number, as in the table) of the score (sum of trial
  points), mean movement time, mean SPARC, mean path-length ratio, workspace volume [L]
  and grip strength;
* the hand paths of the latest session (x-y and y-z projections of each trial);
* a table of every session (date, task, robot help, trials, successes, score, how it
  ended, device stops, whether it is a trend point).

**Which sessions are trend points** (``counts_in_trends``, the one rule, used by the
PDF/PNG report and the window's image alike): game sessions that ran to their end.
Calibration and passive-motion sessions (no game play, no score) and sessions that ended
early (``end_reason`` "ended_by_therapist"), were interrupted, or never ended
(``ended_at`` NULL) are listed in the table but never plotted; a session ended before
``end_reason`` existed (None with ``ended_at`` set) counts as completed.
``trend_series(summaries, key)`` gives the points of one trend; a workspace volume of
0 (no hull) is an artefact and never a point.

A ``.pdf`` output is a multi-page document (``PdfPages``); a ``.png`` output is one tall
figure. The numbers behind the plots come from the pure helper ``session_summaries`` so
they can be checked without drawing anything.

Workspace volume of a session: the volume of the latest calibration recorded for that
session with a positive volume if there is one, else the convex-hull volume of the
session's hand-path samples (``therapy.metrics.workspace_volume``), else None. Grip
strength of a session: the maximum of the trials' ``extra["grip_max_n"]``; sessions
without it have no grip value, and if no session has one the grip panel is replaced by a
note.

``report_image(db_path, patient_id, size_px, session_id=None)`` draws the one-screen
summary for the window (``summary_figure``: a header, trend panels and one session's hand
paths, by default the latest session's) off-screen with matplotlib's Agg canvas and
returns it as an RGB ``uint8`` array of shape (h, w, 3); ``game.render.report_view``
turns it into a surface. Its text is never smaller than ``IMAGE_MIN_TEXT_PX`` pixels:
the layout is computed in pixels and a small image shows fewer panels rather than
smaller text (``IMAGE_FONT_PX``).

Identifiers of the records (``error_aug``, ``aan``, ``protective_stop``, ...) are shown
by their plain names (``REPORT_NAMES``); ``game.labels`` has the window's table, but
``therapy`` never imports ``game``.

matplotlib is imported inside ``build_report`` and ``report_image`` only, never at import
time; ``report_image`` uses a ``Figure`` on its own ``FigureCanvasAgg`` (no pyplot, no
global figure state, no backend switch), so it is safe inside a running pygame window.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from therapy.metrics import workspace_volume
from therapy.records import Records

SUFFIXES = (".pdf", ".png")

#: (summary key, panel title, unit, factor from the summary's SI value to the unit) of
#: the trend panels, in drawing order
TRENDS: tuple[tuple[str, str, str, float], ...] = (
    ("score", "Score", "points", 1.0),
    ("mean_movement_time_s", "Mean movement time", "s", 1.0),
    ("mean_sparc", "Mean SPARC (closer to 0 = smoother)", "SPARC", 1.0),
    ("mean_path_length_ratio", "Mean path-length ratio", "ratio", 1.0),
    ("workspace_volume_m3", "Workspace volume", "L", 1000.0),
    ("grip_max_n", "Grip strength (max)", "N", 1.0),
)
#: the trend panels' titles in the window's image (short: the text there is large)
IMAGE_TITLES: dict[str, str] = {
    "score": "Score (points)", "mean_movement_time_s": "Movement time (s)",
    "mean_sparc": "Smoothness (SPARC)", "mean_path_length_ratio": "Path-length ratio",
    "workspace_volume_m3": "Workspace (L)", "grip_max_n": "Grip max (N)",
}

#: plain names of the identifiers the report shows (kept here: ``therapy`` must not
#: import ``game.labels``): robot-help modes and session modes, how a session ended
#: (``how_ended``), and the device's stop states
REPORT_NAMES: dict[str, dict[str, str]] = {
    "mode": {"off": "no robot help", "none": "no robot help", "assist": "assist",
             "resist": "resist", "channel": "guide channel",
             "error_aug": "error augmentation", "aan": "assist as needed",
             "passive": "passive motion", "calibration": "calibration", "game": "game"},
    "end": {"completed": "completed", "ended_by_therapist": "ended early",
            "interrupted": "interrupted", "open": "not ended"},
    "stop": {"protective_stop": "protective stop", "estop": "emergency stop",
             "fault": "fault"},
}

#: session modes that are no game play (no score, no trials of a task): never trend points
NON_TREND_MODES = ("calibration", "passive")
#: trend keys whose zero is an artefact (no hull: no volume), never a point
POSITIVE_ONLY = ("workspace_volume_m3",)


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
    a point of the trends: not a calibration or passive session (``NON_TREND_MODES``)
    and it ran to its end (``how_ended`` is "completed")."""
    return session.get("mode") not in NON_TREND_MODES and how_ended(session) == "completed"


def trend_series(summaries: list[dict[str, Any]], key: str
                 ) -> tuple[list[int], list[float]]:
    """(session numbers, values) of the trend of ``key`` (a ``TRENDS`` key, SI units as
    in the summaries): the sessions that ``counts_in_trends`` with a finite value
    (positive for ``POSITIVE_ONLY`` keys); session number = ``index`` + 1, as in the
    table."""
    xs: list[int] = []
    ys: list[float] = []
    for s in summaries:
        v = s.get(key)
        if v is None or not counts_in_trends(s):
            continue
        v = float(v)
        if not math.isfinite(v) or (key in POSITIVE_ONLY and v <= 0.0):
            continue
        xs.append(int(s["index"]) + 1)
        ys.append(v)
    return xs, ys


def _mean(values: list[Any]) -> float | None:
    """Mean of the finite numbers in ``values`` (None entries skipped); None if none."""
    xs = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    return sum(xs) / len(xs) if xs else None


def _session_volume(records: Records, session_id: int, trials: list[dict[str, Any]],
                    calibrations: list[dict[str, Any]]) -> tuple[float | None, str]:
    """(volume [m³], source) of one session: the latest calibration of the session with
    a positive volume, else the hull of its hand-path samples if it has a volume; (None,
    "none") otherwise (no samples, or samples that span no volume)."""
    own = [c for c in calibrations
           if c.get("session_id") == session_id and float(c["volume_m3"]) > 0.0]
    if own:  # calibrations_for is ordered by created_at, id: the last one is the latest
        return float(own[-1]["volume_m3"]), "calibration"
    paths = [records.samples_for(session_id, t["index"])[:, 1:4] for t in trials]
    paths = [p for p in paths if len(p)]
    volume = workspace_volume(np.vstack(paths)) if paths else 0.0
    return (volume, "samples") if volume > 0.0 else (None, "none")


def _stops(records: Records, session_id: int) -> dict[str, int]:
    """{device stop type: count} of the session's events (``REPORT_NAMES["stop"]``)."""
    out: dict[str, int] = {}
    for ev in records.events_for(session_id):
        if ev["type"] in REPORT_NAMES["stop"]:
            out[ev["type"]] = out.get(ev["type"], 0) + 1
    return out


def session_summaries(records: Records, patient_id: str) -> list[dict[str, Any]]:
    """One dict per session of the patient (every session, whether or not it is a trend
    point), in start order, with the numbers the report plots: ``session_id``, ``index``
    (0-based; the session number shown is ``index`` + 1), ``started_at``, ``date``,
    ``ended_at``, ``end_reason`` (as recorded, None if absent), ``end`` (``how_ended``),
    ``in_trends`` (``counts_in_trends``), ``task``, ``robot``, ``mode``, ``assist`` (the
    robot-help mode of a game, else None), ``trials``, ``successes``, ``score`` (sum of
    points), ``mean_movement_time_s``, ``mean_sparc``, ``mean_path_length_ratio`` (means
    over the trials that have the metric, else None), ``workspace_volume_m3`` and
    ``workspace_source`` ("calibration", "samples" or "none"), ``grip_max_n`` (max of the
    trials' ``extra["grip_max_n"]``, None if absent), ``stops`` ({device stop type:
    count}). Unknown patient: ``ValueError``."""
    try:
        sessions = records.sessions_for(patient_id)
        calibrations = records.calibrations_for(patient_id)
    except LookupError as e:
        raise ValueError(f"unknown patient {patient_id!r}") from e
    out: list[dict[str, Any]] = []
    for i, s in enumerate(sessions):
        trials = records.trials_for(s["id"])
        grips = [float(t["extra"]["grip_max_n"]) for t in trials
                 if isinstance(t.get("extra"), dict) and t["extra"].get("grip_max_n") is not None]
        volume, source = _session_volume(records, s["id"], trials, calibrations)
        params = s.get("params") or {}
        game = params.get("game") or params.get("task")
        out.append({
            "session_id": s["id"],
            "index": i,
            "started_at": s["started_at"],
            "date": str(s["started_at"])[:16].replace("T", " "),
            "ended_at": s.get("ended_at"),
            "end_reason": s.get("end_reason"),
            "end": how_ended(s),
            "in_trends": counts_in_trends(s),
            "task": str(game) if game else display_name("mode", s["mode"]),
            "robot": s["robot"],
            "mode": s["mode"],
            "assist": params.get("assist") if s["mode"] == "game" else None,
            "trials": len(trials),
            "successes": sum(bool(t["success"]) for t in trials),
            "score": sum(int(t["points"]) for t in trials),
            "mean_movement_time_s": _mean([t["movement_time_s"] for t in trials]),
            "mean_sparc": _mean([t["sparc"] for t in trials]),
            "mean_path_length_ratio": _mean([t["path_length_ratio"] for t in trials]),
            "workspace_volume_m3": volume,
            "workspace_source": source,
            "grip_max_n": max(grips) if grips else None,
            "stops": _stops(records, s["id"]),
        })
    return out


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


def _draw_trend(ax: Any, summaries: list[dict[str, Any]], key: str, title: str,
                unit: str, factor: float = 1.0, mark: int | None = None) -> None:
    """One trend panel for the files (``trend_series`` of ``key`` × ``factor``)."""
    xs, ys = trend_series(summaries, key)
    if mark is not None:  # the session whose hand paths are shown next to the trends
        ax.axvline(mark + 1, color="0.6", lw=1, ls=":", zorder=0)
    ax.plot(xs, [y * factor for y in ys], "o-", color="tab:blue")
    ax.set_title(title, fontsize=10)
    ax.set_ylabel(unit)
    ax.set_xlabel("session")
    _session_axis(ax, xs, summaries, mark)
    ax.ticklabel_format(axis="y", style="sci", scilimits=(-3, 4), useOffset=False)
    ax.grid(True, alpha=0.3)
    if not ys:
        ax.text(0.5, 0.5, "no data", transform=ax.transAxes, ha="center", va="center")


def _draw_trends(axes: list[Any], summaries: list[dict[str, Any]],
                 mark: int | None = None) -> None:
    """The six trend panels (``TRENDS``) on ``axes``; ``mark``: a session index to mark
    with a dotted vertical line."""
    has_grip = bool(trend_series(summaries, "grip_max_n")[0])
    for ax, (key, title, unit, factor) in zip(axes, TRENDS, strict=True):
        if key == "grip_max_n" and not has_grip:
            ax.set_axis_off()
            ax.text(0.5, 0.5, "Grip strength: not recorded in these sessions\n"
                    "(no trial of a completed game session records a grip)",
                    transform=ax.transAxes, ha="center", va="center", fontsize=9,
                    wrap=True)
            continue
        _draw_trend(ax, summaries, key, title, unit, factor, mark)


def _session_words(s: dict[str, Any]) -> str:
    """"#n (task, date)" and, for a session that is no trend point, why."""
    out = f"#{s['index'] + 1} ({s['task']}, {s['date']}"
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


def table_rows(summaries: list[dict[str, Any]]) -> list[list[str]]:
    """The session table's rows (``TABLE_COLUMNS``), one per session, in plain words."""
    return [[str(s["index"] + 1), s["date"], s["task"],
             display_name("mode", s["assist"]) if s["assist"] else "–", str(s["trials"]),
             str(s["successes"]), str(s["score"]), display_name("end", s["end"]),
             _stops_words(s["stops"]), "yes" if counts_in_trends(s) else "no"]
            for s in summaries]


#: the note under the session table
TABLE_NOTE = ("Trends plot completed game sessions only; calibration and passive-motion "
              "sessions, and sessions that ended early, were interrupted or never ended, "
              "are listed here but not plotted.")


def _draw_table(ax: Any, summaries: list[dict[str, Any]]) -> None:
    import textwrap

    ax.set_axis_off()
    ax.set_title("Sessions", fontsize=11, pad=24)
    ax.text(0.5, 1.0, textwrap.fill(TABLE_NOTE, 110), transform=ax.transAxes,
            ha="center", va="bottom", fontsize=7)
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


def build_report(db_path: str | Path, patient_id: str, out_path: str | Path) -> Path:
    """Write the progress report of ``patient_id`` from the records at ``db_path`` to
    ``out_path`` (``.pdf``: several pages; ``.png``: one tall figure) and return its path.
    A bad suffix or an unknown patient is a ``ValueError`` (nothing is written); a patient
    without sessions gets a report that says so."""
    out = _check_out_path(out_path)
    _check_db(db_path)
    with Records(db_path, readonly_ok=True) as records:  # a report only reads
        patient, summaries = _load(records, patient_id)

        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from matplotlib.backends.backend_pdf import PdfPages

        header = _header(patient, summaries)
        latest = summaries[-1] if summaries else None
        out.parent.mkdir(parents=True, exist_ok=True)
        if not summaries:
            fig = plt.figure(figsize=(8.27, 4.0))
            fig.text(0.5, 0.6, header, ha="center", va="center", fontsize=13)
            fig.savefig(out, format=out.suffix.lower()[1:])
            plt.close(fig)
            return out
        n_rows = max(1, len(summaries))
        trends_title = "Trends over completed game sessions (see the table)"
        if out.suffix.lower() == ".pdf":
            with PdfPages(out) as pdf:
                fig, axs = plt.subplots(3, 2, figsize=(8.27, 11.69))
                fig.suptitle(f"{header}\n{trends_title}", fontsize=11)
                _draw_trends(list(axs.flat), summaries)
                fig.tight_layout(rect=(0, 0, 1, 0.93))
                pdf.savefig(fig)
                plt.close(fig)

                fig, axs = plt.subplots(2, 1, figsize=(8.27, 11.69))
                fig.suptitle(header, fontsize=11)
                _draw_paths(axs[0], axs[1], records, latest)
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
            fig = plt.figure(figsize=(10, 16 + table_h))
            grid = fig.add_gridspec(5, 2, height_ratios=(3, 3, 3, 4.5, table_h))
            trend_axes = [fig.add_subplot(grid[r, c]) for r in range(3) for c in range(2)]
            _draw_trends(trend_axes, summaries)
            _draw_paths(fig.add_subplot(grid[3, 0]), fig.add_subplot(grid[3, 1]),
                        records, latest)
            _draw_table(fig.add_subplot(grid[4, :]), summaries)
            fig.suptitle(f"{header}\n{trends_title}", fontsize=12)
            fig.tight_layout(rect=(0, 0, 1, 0.95))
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
                  session: dict[str, Any] | None, has_paths: bool
                  ) -> list[list[str]]:
    """The image's header: per line, its wordings from the longest to the shortest (the
    shortest is cut to fit, so it starts with what matters most)."""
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
    if k:
        lines.append([f"Trends: the {_plural(k, 'completed game session')} of {n}, "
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
        task, date = session["task"], session["date"]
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
                 s: float, pt: float) -> float:
    """The header lines at the top left, each fitted to the width (a trends line and a
    session line share one line when both fit); returns its height [px]."""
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
    return pad + len(lines) * line_px + 0.25 * line_px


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
    ax.yaxis.set_major_locator(MaxNLocator(nbins=ny, min_n_ticks=2))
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


def _image_trend(ax: Any, summaries: list[dict[str, Any]], key: str,
                 mark: int | None, pts: dict[str, float], data_px: tuple[float, float],
                 tick_px: float) -> None:
    xs, ys = trend_series(summaries, key)
    factor = next(f for k, _, _, f in TRENDS if k == key)
    ys = [y * factor for y in ys]
    nx = _style_axes(ax, pts["tick"], data_px, 2, tick_px)
    if mark is not None:
        ax.axvline(mark + 1, color="0.45", lw=1.5, ls=":", zorder=0)
    ax.plot(xs, ys, "o-", color="tab:blue", lw=2, ms=6)
    ax.set_title(IMAGE_TITLES[key], fontsize=pts["title"], pad=6, y=1.0)
    _session_axis(ax, xs, summaries, mark, nbins=nx)
    if ys:
        ax.set_ylim(*_ylim(ys))
    else:
        ax.set_yticks([])
        ax.text(0.5, 0.5, "no data", transform=ax.transAxes, ha="center", va="center",
                fontsize=pts["tick"])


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
                   size_px: tuple[int, int]) -> Any:
    """The window's one-screen summary as a matplotlib ``Figure`` of ``size_px`` pixels
    on its own ``FigureCanvasAgg`` (not drawn yet): a header (patient, which sessions
    the trends show, the session whose hand paths are shown), the trend panels that have
    data (score first) and the hand paths of ``session`` (marked on the trends with a
    dotted line), as many as ``image_layout`` fits with text of ``IMAGE_FONT_PX``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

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
                                                          bool(paths)), w, h, s, pts["head"])
    if not summaries:
        return fig
    keys = [k for k, *_ in TRENDS if k == "score" or trend_series(summaries, k)[0]]
    trend_areas, path_areas = image_layout(size_px, header_px, len(keys),
                                           2 if paths else 0)
    mark = None if session is None else session["index"]
    for key, (x, y, dw, dh) in zip(keys, trend_areas, strict=False):
        ax = fig.add_axes((x / w, y / h, dw / w, dh / h))
        _image_trend(ax, summaries, key, mark, pts, (dw, dh), tick_px)
    for which, (x, y, dw, dh) in zip(("x-y", "y-z"), path_areas, strict=False):
        ax = fig.add_axes((x / w, y / h, dw / w, dh / h))
        _image_paths(ax, which, paths, pts, (dw, dh), tick_px)
    return fig


def report_image(db_path: str | Path, patient_id: str, size_px: tuple[int, int],
                 session_id: int | None = None) -> np.ndarray:
    """The one-screen summary of ``patient_id`` (``summary_figure``: trends over the
    completed game sessions and the hand paths of ``session_id``, default the latest
    session) drawn off-screen with matplotlib's Agg canvas at ``size_px`` = (width,
    height) pixels: an RGB ``uint8`` array of shape (height, width, 3). A missing
    database, an unknown patient, a session that is not the patient's, or a size under
    ``IMAGE_MIN_PX`` is a ``ValueError``; a patient without sessions gets an image that
    says so."""
    w, h = _check_size(size_px)
    _check_db(db_path)
    with Records(db_path, readonly_ok=True) as records:  # a report only reads
        patient, summaries = _load(records, patient_id)
        session = _pick_session(summaries, patient_id, session_id)
        fig = summary_figure(records, patient, summaries, session, (w, h))
    fig.canvas.draw()
    rgba = np.asarray(fig.canvas.buffer_rgba())
    out = np.full((h, w, 3), 255, dtype=np.uint8)  # exact size even if Agg rounds
    ch, cw = min(h, rgba.shape[0]), min(w, rgba.shape[1])
    out[:ch, :cw] = rgba[:ch, :cw, :3]
    return out

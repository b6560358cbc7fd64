"""Progress reports for one patient (issue 5, "Reports").

``build_report(db_path, patient_id, out_path)`` reads the patient's sessions from
``therapy.records`` and draws, with matplotlib:

* trends over sessions (x = session index, labelled with the start date) of the score
  (sum of trial points), mean movement time, mean SPARC, mean path-length ratio,
  workspace volume and grip strength;
* the hand paths of the latest session (x-y and y-z projections of each trial);
* a table of sessions (date, task, trials, successes, score).

A ``.pdf`` output is a multi-page document (``PdfPages``); a ``.png`` output is one tall
figure. The numbers behind the plots come from the pure helper ``session_summaries`` so
they can be checked without drawing anything.

Workspace volume of a session: the volume of the latest calibration recorded for that
session if there is one, else the convex-hull volume of the session's hand-path samples
(``therapy.metrics.workspace_volume``). Grip strength of a session: the maximum of the
trials' ``extra["grip_max_n"]``; sessions without it have no grip value, and if no
session has one the grip panel is replaced by a note.

``report_image(db_path, patient_id, size_px, session_id=None)`` draws the one-screen
summary for the window (the six trend panels and one session's hand paths, by default the
latest session's) off-screen with matplotlib's Agg canvas and returns it as an RGB
``uint8`` array of shape (h, w, 3); ``game.render.report_view`` turns it into a surface.
Both use the same drawing helpers (``_draw_trends``, ``_draw_paths``) on axes they are
given.

matplotlib is imported inside ``build_report`` and ``report_image`` only, never at import
time; ``report_image`` uses a ``Figure`` on its own ``FigureCanvasAgg`` (no pyplot, no
global figure state, no backend switch), so it is safe inside a running pygame window.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from therapy.metrics import workspace_volume
from therapy.records import Records

SUFFIXES = (".pdf", ".png")

#: (summary key, panel title, y label) of the trend panels, in drawing order
TRENDS: tuple[tuple[str, str, str], ...] = (
    ("score", "Score", "points"),
    ("mean_movement_time_s", "Mean movement time", "s"),
    ("mean_sparc", "Mean SPARC (closer to 0 = smoother)", "SPARC"),
    ("mean_path_length_ratio", "Mean path-length ratio", "ratio"),
    ("workspace_volume_m3", "Workspace volume", "m³"),
    ("grip_max_n", "Grip strength (max)", "N"),
)


def _mean(values: list[Any]) -> float | None:
    """Mean of the finite numbers in ``values`` (None entries skipped); None if none."""
    xs = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    return sum(xs) / len(xs) if xs else None


def _session_volume(records: Records, session_id: int, trials: list[dict[str, Any]],
                    calibrations: list[dict[str, Any]]) -> tuple[float | None, str]:
    """(volume [m³], source) of one session: latest calibration of the session, else the
    hull of its hand-path samples; (None, "none") when there are no samples."""
    own = [c for c in calibrations if c.get("session_id") == session_id]
    if own:  # calibrations_for is ordered by created_at, id: the last one is the latest
        return float(own[-1]["volume_m3"]), "calibration"
    paths = [records.samples_for(session_id, t["index"])[:, 1:4] for t in trials]
    paths = [p for p in paths if len(p)]
    if not paths:
        return None, "none"
    return workspace_volume(np.vstack(paths)), "samples"


def session_summaries(records: Records, patient_id: str) -> list[dict[str, Any]]:
    """One dict per session of the patient, in start order, with the numbers the report
    plots: ``session_id``, ``index`` (0-based), ``started_at``, ``date``, ``task``,
    ``robot``, ``mode``, ``trials``, ``successes``, ``score`` (sum of points),
    ``mean_movement_time_s``, ``mean_sparc``, ``mean_path_length_ratio`` (means over the
    trials that have the metric, else None), ``workspace_volume_m3`` and
    ``workspace_source`` ("calibration", "samples" or "none"), ``grip_max_n`` (max of the
    trials' ``extra["grip_max_n"]``, None if absent). Unknown patient: ``ValueError``."""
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
        out.append({
            "session_id": s["id"],
            "index": i,
            "started_at": s["started_at"],
            "date": str(s["started_at"])[:16].replace("T", " "),
            "task": str(params.get("game") or params.get("task") or s["mode"]),
            "robot": s["robot"],
            "mode": s["mode"],
            "trials": len(trials),
            "successes": sum(bool(t["success"]) for t in trials),
            "score": sum(int(t["points"]) for t in trials),
            "mean_movement_time_s": _mean([t["movement_time_s"] for t in trials]),
            "mean_sparc": _mean([t["sparc"] for t in trials]),
            "mean_path_length_ratio": _mean([t["path_length_ratio"] for t in trials]),
            "workspace_volume_m3": volume,
            "workspace_source": source,
            "grip_max_n": max(grips) if grips else None,
        })
    return out


def _check_out_path(out_path: str | Path) -> Path:
    path = Path(out_path)
    if path.suffix.lower() not in SUFFIXES:
        raise ValueError(f"report file must end in {' or '.join(SUFFIXES)}, got {str(path)!r}")
    return path


def _draw_trend(ax: Any, summaries: list[dict[str, Any]], key: str, title: str,
                ylabel: str, mark: int | None = None) -> None:
    xs = [s["index"] + 1 for s in summaries]
    ys = [np.nan if s[key] is None else float(s[key]) for s in summaries]
    if mark is not None:  # the session whose hand paths are shown next to the trends
        ax.axvline(mark + 1, color="0.6", lw=1, ls=":", zorder=0)
    ax.plot(xs, ys, "o-", color="tab:blue")
    ax.set_title(title, fontsize=10)
    ax.set_ylabel(ylabel)
    ax.set_xlabel("session")
    ax.set_xticks(xs)
    ax.ticklabel_format(axis="y", style="sci", scilimits=(-3, 4), useOffset=False)
    ax.grid(True, alpha=0.3)
    if all(np.isnan(ys)):
        ax.text(0.5, 0.5, "no data", transform=ax.transAxes, ha="center", va="center")


def _draw_trends(axes: list[Any], summaries: list[dict[str, Any]],
                 mark: int | None = None) -> None:
    """The six trend panels (``TRENDS``) on ``axes``; ``mark``: a session index to mark
    with a dotted vertical line."""
    has_grip = any(s["grip_max_n"] is not None for s in summaries)
    for ax, (key, title, ylabel) in zip(axes, TRENDS, strict=True):
        if key == "grip_max_n" and not has_grip:
            ax.set_axis_off()
            ax.text(0.5, 0.5, "Grip strength: not recorded in these sessions\n"
                    "(no trial carries grip_max_n)", transform=ax.transAxes,
                    ha="center", va="center", fontsize=9, wrap=True)
            continue
        _draw_trend(ax, summaries, key, title, ylabel, mark)


def _draw_paths(ax_xy: Any, ax_yz: Any, records: Records,
                latest: dict[str, Any] | None, which: str = "latest session",
                legend: bool = True, title_size: float = 9, title_sep: str = ", "
                ) -> None:
    """The hand paths (x-y and y-z projections, one line per trial; failed trials
    dashed) of the session summarised by ``latest`` (None: no session), titled
    "``which`` #n (task, date)"."""
    for ax, (la, lb) in ((ax_xy, ("x [m]", "y [m]")), (ax_yz, ("y [m]", "z [m]"))):
        ax.set_xlabel(la)
        ax.set_ylabel(lb)
        ax.grid(True, alpha=0.3)
        ax.set_aspect("equal", adjustable="datalim")
    title = which if latest is None else \
        f"{which} #{latest['index'] + 1} ({latest['task']}, {latest['date']})"
    ax_xy.set_title(f"Hand paths x-y{title_sep}{title}", fontsize=title_size)
    ax_yz.set_title(f"Hand paths y-z{title_sep}{title}", fontsize=title_size)
    drawn = 0
    if latest is not None:
        for t in records.trials_for(latest["session_id"]):
            p = records.samples_for(latest["session_id"], t["index"])
            if not len(p):
                continue
            style = "-" if t["success"] else "--"
            ax_xy.plot(p[:, 1], p[:, 2], style, lw=1, label=f"trial {t['index']}")
            ax_yz.plot(p[:, 2], p[:, 3], style, lw=1)
            drawn += 1
    if drawn == 0:
        for ax in (ax_xy, ax_yz):
            ax.text(0.5, 0.5, "no hand-path samples", transform=ax.transAxes,
                    ha="center", va="center")
    elif legend and drawn <= 12:
        ax_xy.legend(fontsize=6, loc="best")


def _draw_table(ax: Any, summaries: list[dict[str, Any]]) -> None:
    ax.set_axis_off()
    ax.set_title("Sessions", fontsize=11)
    cols = ("#", "date (UTC)", "task", "trials", "successes", "score")
    rows = [[str(s["index"] + 1), s["date"], s["task"], str(s["trials"]),
             str(s["successes"]), str(s["score"])] for s in summaries]
    table = ax.table(cellText=rows, colLabels=cols, loc="upper center", cellLoc="center")
    table.auto_set_font_size(False)
    table.set_fontsize(8)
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
    with Records(db_path) as records:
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
        if out.suffix.lower() == ".pdf":
            with PdfPages(out) as pdf:
                fig, axs = plt.subplots(3, 2, figsize=(8.27, 11.69))
                fig.suptitle(header + "\nTrends over sessions", fontsize=11)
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

                fig, ax = plt.subplots(figsize=(8.27, max(3.0, 1.5 + 0.3 * n_rows)))
                fig.suptitle(header, fontsize=11)
                _draw_table(ax, summaries)
                pdf.savefig(fig)
                plt.close(fig)
                info = pdf.infodict()
                info["Title"] = f"Progress report {patient['id']}"
        else:
            table_h = max(2.5, 0.8 + 0.3 * n_rows)
            fig = plt.figure(figsize=(10, 16 + table_h))
            grid = fig.add_gridspec(5, 2, height_ratios=(3, 3, 3, 4.5, table_h))
            trend_axes = [fig.add_subplot(grid[r, c]) for r in range(3) for c in range(2)]
            _draw_trends(trend_axes, summaries)
            _draw_paths(fig.add_subplot(grid[3, 0]), fig.add_subplot(grid[3, 1]),
                        records, latest)
            _draw_table(fig.add_subplot(grid[4, :]), summaries)
            fig.suptitle(header, fontsize=12)
            fig.tight_layout(rect=(0, 0, 1, 0.96))
            fig.savefig(out, dpi=80)
            plt.close(fig)
    return out


#: report_image: the smallest image it draws [px]; the sizes (w, h) of a landscape and a
#: portrait image at which the fonts have their nominal point sizes (100 dpi; the dpi
#: scales with the image)
IMAGE_MIN_PX = 200
IMAGE_NOMINAL_PX = (1200, 560)
IMAGE_NOMINAL_PORTRAIT_PX = (800, 1000)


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


def draw_summary(fig: Any, records: Records, patient: dict[str, Any],
                 summaries: list[dict[str, Any]], session: dict[str, Any] | None) -> None:
    """The one-screen summary on ``fig`` (a matplotlib ``Figure``): the header, the six
    trend panels and the hand paths of ``session`` (marked on the trends). Landscape
    figures put the paths in a column at the right, others in a row below."""
    w, h = fig.get_size_inches()
    if not summaries:
        fig.text(0.5, 0.55, _header(patient, summaries), ha="center", va="center",
                 fontsize=13)
        return
    latest = session is summaries[-1]
    if w >= 1.4 * h:
        grid = _grid(fig, 2, 4, width_ratios=(1, 1, 1, 1.15))
        trend_axes = [fig.add_subplot(grid[r, c]) for r in range(2) for c in range(3)]
        path_axes = (fig.add_subplot(grid[0, 3]), fig.add_subplot(grid[1, 3]))
    else:
        grid = _grid(fig, 4, 2, height_ratios=(1, 1, 1, 1.3))
        trend_axes = [fig.add_subplot(grid[r, c]) for r in range(3) for c in range(2)]
        path_axes = (fig.add_subplot(grid[3, 0]), fig.add_subplot(grid[3, 1]))
    _draw_trends(trend_axes, summaries, mark=None if session is None else session["index"])
    _draw_paths(path_axes[0], path_axes[1], records, session,
                which="latest session" if latest else "session", legend=False,
                title_size=8, title_sep="\n")
    fig.suptitle(_header(patient, summaries), fontsize=11, y=1.0 - 0.08 / h)


#: report_image's margins [in] (at its dpi the fonts' point sizes are fixed in inches):
#: left, right, bottom, top (two header lines), and the gaps between panels
_MARGINS_IN = (0.75, 0.15, 0.5, 0.72)
_GAPS_IN = (0.85, 0.8)


def _grid(fig: Any, nrows: int, ncols: int, **ratios: Any) -> Any:
    """A gridspec with fixed margins and gaps in inches: matplotlib's layout engines
    (tight, constrained) measure every text first and took ~0.4 s of a 0.8 s image."""
    w, h = fig.get_size_inches()
    left, right, bottom, top = _MARGINS_IN
    gap_w, gap_h = _GAPS_IN
    ax_w = max(0.1, (w - left - right - (ncols - 1) * gap_w) / ncols)
    ax_h = max(0.1, (h - bottom - top - (nrows - 1) * gap_h) / nrows)
    return fig.add_gridspec(nrows, ncols, left=left / w, right=1.0 - right / w,
                            bottom=bottom / h, top=1.0 - top / h, wspace=gap_w / ax_w,
                            hspace=gap_h / ax_h, **ratios)


def report_image(db_path: str | Path, patient_id: str, size_px: tuple[int, int],
                 session_id: int | None = None) -> np.ndarray:
    """The one-screen summary of ``patient_id`` (``draw_summary``: trends over sessions
    and the hand paths of ``session_id``, default the latest session) drawn off-screen
    with matplotlib's Agg canvas at ``size_px`` = (width, height) pixels: an RGB
    ``uint8`` array of shape (height, width, 3). A missing database, an unknown patient,
    a session that is not the patient's, or a size under ``IMAGE_MIN_PX`` is a
    ``ValueError``; a patient without sessions gets an image that says so."""
    w, h = _check_size(size_px)
    _check_db(db_path)
    with Records(db_path) as records:
        patient, summaries = _load(records, patient_id)
        session = _pick_session(summaries, patient_id, session_id)

        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

        nw, nh = IMAGE_NOMINAL_PX if w >= 1.4 * h else IMAGE_NOMINAL_PORTRAIT_PX
        dpi = 100.0 * min(w / nw, h / nh)
        dpi = min(200.0, max(40.0, dpi))
        fig = Figure(figsize=(w / dpi, h / dpi), dpi=dpi)
        canvas = FigureCanvasAgg(fig)
        draw_summary(fig, records, patient, summaries, session)
    canvas.draw()
    rgba = np.asarray(canvas.buffer_rgba())
    out = np.full((h, w, 3), 255, dtype=np.uint8)  # exact size even if Agg rounds
    ch, cw = min(h, rgba.shape[0]), min(w, rgba.shape[1])
    out[:ch, :cw] = rgba[:ch, :cw, :3]
    return out

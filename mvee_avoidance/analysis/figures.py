"""
The paper's Figure 12 (a)-(g) from an episode record, as PNG files.

Panels (METHOD.md section 8), all against sim time:

(a) minimum distance of each robot segment to the obstacles: perceived (solid) and true (dashed,
    from the simulator's ground truth), one colour per segment CP1..CPS, with the protective
    distance; (b)(c) the control point forces F_i in y and in z; (d)(e) the priority weights W_i
    in y and in z; (f) the reaction force F_react in y and z; (g) the tool's distance to the goal
    with the 1 cm goal tolerance.

Protective stops are shaded in every panel. matplotlib's object API with the Agg canvas is used
directly (no pyplot, no display, no global backend switch).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from mvee_avoidance.analysis.episode import EpisodeRecord, segment_labels

#: (file stem, panel title) of each panel, in the paper's order.
PANELS = (
    ('fig12a_min_distance', '(a) Minimum distance of each segment'),
    ('fig12b_force_y', '(b) Control point forces in y'),
    ('fig12c_force_z', '(c) Control point forces in z'),
    ('fig12d_weight_y', '(d) Priority weights W in y'),
    ('fig12e_weight_z', '(e) Priority weights W in z'),
    ('fig12f_reaction_force', '(f) Reaction force in y and z'),
    ('fig12g_goal_distance', '(g) Distance to goal'),
)
OVERVIEW = 'figure12'
_STOP_COLOR = '#d62728'
#: Panel (a) shows distances up to this value (m); farther ones leave the axis.
DISTANCE_YLIM = 1.5
_PANEL_SIZE = (6.4, 3.6)   # inches
_DPI = 120


def _colors(n: int) -> list:
    from matplotlib import colormaps
    cmap = colormaps['tab10']
    return [cmap(i % 10) for i in range(n)]


def _finite_or_nan(values: np.ndarray) -> np.ndarray:
    return np.where(np.isfinite(values), values, np.nan)


def _no_data(ax, what: str) -> None:
    ax.text(0.5, 0.5, f'no {what} recorded', transform=ax.transAxes, ha='center', va='center',
            color='0.4')


def _shade_stops(ax, record: EpisodeRecord) -> bool:
    stops = record.protective_stops
    for index, (start, end, _) in enumerate(stops):
        ax.axvspan(start, max(end, start + 1e-3), color=_STOP_COLOR, alpha=0.12, lw=0,
                   label='protective stop' if index == 0 else None)
    return bool(stops)


def _finish(ax, title: str, ylabel: str, legend_handles=None) -> None:
    ax.set_title(f'Fig. 12{title}')
    ax.set_xlabel('time (s)')
    ax.set_ylabel(ylabel)
    ax.grid(True, alpha=0.3)
    handles, labels = ax.get_legend_handles_labels()
    if legend_handles:
        handles, labels = handles + legend_handles, labels + [h.get_label()
                                                              for h in legend_handles]
    if handles:
        ax.legend(handles, labels, fontsize='small', loc='best', ncol=2 if len(handles) > 4 else 1)


def draw_min_distance(ax, record: EpisodeRecord, protective_distance: float | None = None,
                      distance_ylim: float | None = DISTANCE_YLIM) -> None:
    """
    Panel (a): per-segment perceived (solid) and true (dashed) clearance, m.

    The y axis stops at `distance_ylim` (m) when the distances go beyond it, so the close
    range that matters stays readable (None: automatic).
    """
    labels = segment_labels(record.n_segments)
    colors = _colors(record.n_segments)
    has_perceived, has_truth = len(record.t_ctrl) > 0, len(record.t_truth) > 0
    for i, (label, color) in enumerate(zip(labels, colors)):
        if has_perceived:
            ax.plot(record.t_ctrl, _finite_or_nan(record.clearance[:, i]), color=color, lw=1.3,
                    label=label)
        if has_truth:
            ax.plot(record.t_truth, _finite_or_nan(record.true_clearance[:, i]), color=color,
                    lw=1.0, ls='--', label=None if has_perceived else label)
    if protective_distance is not None:
        ax.axhline(protective_distance, color=_STOP_COLOR, ls=':', lw=1.2,
                   label=f'protective distance {protective_distance * 100:.0f} cm')
    _shade_stops(ax, record)
    if not (has_perceived or has_truth):
        _no_data(ax, 'distances')
    style = []
    if has_perceived:
        style.append(Line2D([], [], color='0.2', lw=1.3, label='perceived'))
    if has_truth:
        style.append(Line2D([], [], color='0.2', lw=1.0, ls='--', label='true (simulator)'))
    ylabel = 'minimum distance (m)'
    finite = [v[np.isfinite(v)] for v in (record.clearance, record.true_clearance)]
    finite = np.concatenate(finite) if finite else np.empty(0)
    if distance_ylim is not None and finite.size and finite.max() > distance_ylim:
        ax.set_ylim(min(0.0, finite.min() - 0.02), distance_ylim)
        ylabel += f', axis cut at {distance_ylim:g} m'
    _finish(ax, PANELS[0][1], ylabel, style)


def draw_segment_vectors(ax, record: EpisodeRecord, which: str, axis: int, title: str) -> None:
    """Panels (b)-(e): one component (axis 0/1/2 = x/y/z) of F_i ('forces') or W_i ('weights')."""
    values = record.forces if which == 'forces' else record.weights
    component = 'xyz'[axis]
    if len(record.t_ctrl):
        for i, (label, color) in enumerate(
                zip(segment_labels(record.n_segments), _colors(record.n_segments))):
            ax.plot(record.t_ctrl, values[:, i, axis], color=color, lw=1.2, label=label)
    else:
        _no_data(ax, 'controller diagnostics')
    _shade_stops(ax, record)
    ylabel = f'force $F_{{i,{component}}}$ (N)' if which == 'forces' \
        else f'weight $W_{{i}}^{{{component}}}$ (-)'
    _finish(ax, title, ylabel)


def draw_reaction_force(ax, record: EpisodeRecord) -> None:
    """Panel (f): F_react in y and z, N."""
    if len(record.t_ctrl):
        ax.plot(record.t_ctrl, record.reaction_force[:, 1], color='tab:blue', lw=1.2,
                label='$F_{react,y}$')
        ax.plot(record.t_ctrl, record.reaction_force[:, 2], color='tab:orange', lw=1.2,
                label='$F_{react,z}$')
    else:
        _no_data(ax, 'controller diagnostics')
    _shade_stops(ax, record)
    _finish(ax, PANELS[5][1], 'reaction force (N)')


def draw_goal_distance(ax, record: EpisodeRecord) -> None:
    """Panel (g): |x_e - x_g| in m, with the goal tolerance and the time the goal is reached."""
    if len(record.t_joint):
        ax.plot(record.t_joint, record.goal_distance, color='tab:green', lw=1.4,
                label='distance to goal')
        reached = record.goal_reached_time()
        if reached is not None:
            ax.axvline(reached, color='0.3', ls='--', lw=1.0,
                       label=f'goal reached at {reached:.2f} s')
    else:
        _no_data(ax, 'joint states')
    ax.axhline(record.goal_tolerance, color=_STOP_COLOR, ls=':', lw=1.2,
               label=f'tolerance {record.goal_tolerance * 100:.0f} cm')
    ax.set_ylim(bottom=0.0)
    _shade_stops(ax, record)
    _finish(ax, PANELS[6][1], 'distance to goal (m)')


def draw_speed_scale(ax, record: EpisodeRecord) -> None:
    """
    Extra overview panel (not in the paper).

    the speed scale of the speed and separation monitoring.
    """
    if len(record.t_ctrl):
        ax.plot(record.t_ctrl, record.speed_scale, color='tab:purple', lw=1.2, label='speed scale')
    else:
        _no_data(ax, 'controller diagnostics')
    ax.set_ylim(-0.05, 1.05)
    _shade_stops(ax, record)
    ax.set_title('Speed scale and protective stops (not in the paper)')
    ax.set_xlabel('time (s)')
    ax.set_ylabel('speed scale (-)')
    ax.grid(True, alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize='small', loc='best')


def _draw_panel(ax, index: int, record: EpisodeRecord, protective_distance, distance_ylim) -> None:
    if index == 0:
        draw_min_distance(ax, record, protective_distance, distance_ylim)
    elif index in (1, 2):
        draw_segment_vectors(ax, record, 'forces', index, PANELS[index][1])
    elif index in (3, 4):
        draw_segment_vectors(ax, record, 'weights', index - 2, PANELS[index][1])
    elif index == 5:
        draw_reaction_force(ax, record)
    else:
        draw_goal_distance(ax, record)


def _save(figure: Figure, path: Path, dpi: int) -> Path:
    FigureCanvasAgg(figure)
    figure.savefig(path, dpi=dpi, format='png')
    return path


def figure12(record: EpisodeRecord, out_dir, protective_distance: float | None = None,
             distance_ylim: float | None = DISTANCE_YLIM, dpi: int = _DPI) -> list[Path]:
    """
    Write the paper's Figure 12 (a)-(g) as one PNG per panel plus the overview figure12.png.

    Parameters
    ----------
    record : EpisodeRecord
        The episode to plot.
    out_dir : str or pathlib.Path
        Folder for the PNG files (created if missing).
    protective_distance : float, optional
        Protective stop distance drawn in panel (a), m (default: record.protective_distance).
    distance_ylim : float or None
        Upper end of panel (a)'s distance axis when distances go beyond it, m (None: automatic).
    dpi : int
        Resolution of the PNG files.

    Returns
    -------
    list of pathlib.Path
        The seven panel files in PANELS order, then figure12.png.

    """
    if not isinstance(record, EpisodeRecord):
        raise ValueError(f'record must be an EpisodeRecord, got {type(record).__name__}')
    if protective_distance is None:
        protective_distance = record.protective_distance
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for index, (stem, _) in enumerate(PANELS):
        figure = Figure(figsize=_PANEL_SIZE, layout='constrained')
        _draw_panel(figure.add_subplot(), index, record, protective_distance, distance_ylim)
        paths.append(_save(figure, out_dir / f'{stem}.png', dpi))
    figure = Figure(figsize=(13.0, 15.0), layout='constrained')
    axes = figure.subplots(4, 2).ravel()
    for index in range(len(PANELS)):
        _draw_panel(axes[index], index, record, protective_distance, distance_ylim)
    draw_speed_scale(axes[7], record)
    summary = record.summary()
    reached = 'reached' if summary['goal_reached'] else 'NOT reached'
    clearance = summary['min_true_clearance']
    clearance_text = 'n/a' if clearance is None else f'{clearance * 100:.1f} cm'
    stops = summary['protective_stops']['count']
    figure.suptitle(f'Figure 12: MVEE reaction motion (goal {reached}, minimum true clearance '
                    f'{clearance_text}, {stops} protective stop(s))')
    paths.append(_save(figure, out_dir / f'{OVERVIEW}.png', max(60, dpi * 3 // 4)))
    return paths

"""Matplotlib figures of the report (Agg canvas, no display): colours, the shared figure frame,
Figure 1 (learning curves) and Figure 2 (level parameters over training)."""

from __future__ import annotations

import math
import pathlib
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from ued_ros.analysis.curves import SAVGOL_ORDER, SAVGOL_WINDOW
from ued_ros.analysis.labels import PAPER_ALGOS, algo_label


_COLORS = ('#1f77b4', '#ff7f0e', '#2ca02c', '#d62728', '#9467bd', '#8c564b', '#e377c2',
           '#7f7f7f', '#bcbd22', '#17becf')
_SPACE_COLORS = ('#393b79', '#8c6d31', '#637939', '#843c39', '#7b4173', '#3182bd',
                 '#e6550d', '#31a354', '#756bb1', '#636363')


def _color(algo: str) -> str:
    order = list(PAPER_ALGOS)
    base, at, _ = algo.partition('@')
    i = order.index(base) if base in order else len(order) + (sum(map(ord, base)) % 3)
    # Another level space (``algo@space``): a second palette, one colour per algorithm.
    return (_SPACE_COLORS if at else _COLORS)[i % len(_SPACE_COLORS if at else _COLORS)]


def _new_figure(nrows: int, ncols: int, w: float = 5.2, h: float = 3.8):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w * ncols, h * nrows + 1.0), dpi=110)
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    return fig, axes


def _steps_axis(ax) -> None:
    from matplotlib.ticker import EngFormatter

    ax.xaxis.set_major_formatter(EngFormatter(sep=''))
    ax.set_xlabel('env steps (protagonist, all slots)')
    ax.grid(True, alpha=0.3)


def _finish(fig, title: str, entries: Mapping[str, Any], foot: Sequence[str],
            path: pathlib.Path) -> None:
    """Suptitle, one shared legend under the panels, a footnote; save as PNG."""
    import textwrap

    width, height = fig.get_size_inches()
    foot = [part for line in foot for part in textwrap.wrap(line, int(width * 19))]
    ncol = max(1, min(len(entries), int(width // 2.2)))
    rows = math.ceil(len(entries) / ncol) if entries else 0
    bottom = (0.12 + rows * 0.24 + len(foot) * 0.15 + 0.1) / height
    fig.suptitle(title, fontsize=11)
    fig.tight_layout(rect=(0, bottom, 1, 1))
    if entries:
        fig.legend(list(entries.values()), list(entries), loc='lower center', ncol=ncol,
                   fontsize=8, frameon=False,
                   bbox_to_anchor=(0.5, (len(foot) * 0.15 + 0.08) / height))
    if foot:
        fig.text(0.01, 0.01, '\n'.join(foot), fontsize=7, va='bottom')
    fig.savefig(path)


def _seed_text(counts: Iterable[int]) -> str:
    counts = sorted(set(counts))
    if not counts:
        return '0 seeds'
    n = f'{counts[0]}' if len(counts) == 1 else f'{counts[0]}-{counts[-1]}'
    return f'{n} seed{"" if counts == [1] else "s"}'


def plot_learning_curves(curves: Mapping[str, Mapping[str, dict[str, np.ndarray]]],
                         seeds: Mapping[tuple[str, str], int], path: pathlib.Path) -> None:
    """Figure 1: one panel per env, mean and 95 % CI over seeds per algorithm."""
    from matplotlib.lines import Line2D

    envs = list(curves)
    ncols = min(3, max(1, len(envs)))
    nrows = max(1, math.ceil(len(envs) / ncols))
    fig, axes = _new_figure(nrows, ncols)
    used: dict[str, list[int]] = {}
    for i, env in enumerate(envs):
        ax = axes[i // ncols][i % ncols]
        for algo, c in curves[env].items():
            if not c['step'].size:
                continue
            used.setdefault(algo, []).append(seeds.get((env, algo), 0))
            ax.plot(c['step'], c['mean'], color=_color(algo), lw=1.8,
                    marker='o' if c['step'].size < 15 else None, ms=3)
            if np.isfinite(c['lo']).any():
                ax.fill_between(c['step'], c['lo'], c['hi'], color=_color(algo), alpha=0.18,
                                lw=0)
        ax.set_title(env)
        ax.set_ylabel('episode return (unmodified env)')
        _steps_axis(ax)
        if not ax.lines:
            ax.text(0.5, 0.5, 'no evaluation data', ha='center', va='center',
                    transform=ax.transAxes)
    for j in range(len(envs), nrows * ncols):
        axes[j // ncols][j % ncols].set_visible(False)
    entries = {f'{algo_label(a)} ({_seed_text(n)})': Line2D([], [], color=_color(a), lw=2)
               for a, n in used.items()}
    foot = ['Periodic deterministic evaluation of the protagonist on the unmodified env '
            '(logs/<role>/eval.csv). Line: mean over seeds; band: 95 % bootstrap CI over '
            'seeds (none with one seed).']
    _finish(fig, 'Learning curves (Figure 1)', entries, foot, path)


def plot_level_trends(env: str, trends: Mapping[str, Mapping[str, dict[str, Any]]],
                      specs: Mapping[str, Any], path: pathlib.Path, width: float) -> None:
    """Figure 2 for one env: a panel per parameter, a smoothed mean line per algorithm."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    params = list(trends)
    ncols = min(3, max(1, len(params)))        # one panel per varied parameter, 3 a row
    nrows = max(1, math.ceil(len(params) / ncols))
    fig, axes = _new_figure(nrows, ncols, w=5.6, h=4.0)
    for k in range(len(params), nrows * ncols):
        axes[k // ncols][k % ncols].set_visible(False)
    used: dict[str, list[int]] = {}
    windows: dict[tuple[int, 'int | None'], set[str]] = {}
    for i, name in enumerate(params):
        ax = axes[i // ncols][i % ncols]
        spec = specs.get(name)
        if spec is not None:
            ax.axhspan(spec.train_low, spec.train_high, color='0.88', alpha=0.5, lw=0)
            ax.axhline(spec.default, color='k', ls=':', lw=1)
            ax.set_ylabel(f'{name} [{spec.unit}]')
        else:
            ax.set_ylabel(name)
        for algo, tr in trends[name].items():
            if not tr['x'].size:
                continue
            used.setdefault(algo, []).append(tr['seeds'])
            ax.plot(tr['x'], tr['raw'], color=_color(algo), lw=0.7, alpha=0.35)
            ax.plot(tr['x'], tr['smooth'], color=_color(algo), lw=1.9)
            if tr['window'] != SAVGOL_WINDOW:
                windows.setdefault((int(tr['x'].size), tr['window']), set()).add(
                    algo_label(algo))
        ax.set_title(f'{env}: {name}')
        _steps_axis(ax)
        if not any(tr['x'].size for tr in trends[name].values()):
            ax.text(0.5, 0.5, 'no training levels logged', ha='center', va='center',
                    transform=ax.transAxes)
    entries: dict[str, Any] = {f'{algo_label(a)} ({_seed_text(n)})':
                               Line2D([], [], color=_color(a), lw=2) for a, n in used.items()}
    entries['default value'] = Line2D([], [], color='k', ls=':', lw=1)
    entries['training range'] = Patch(color='0.88', alpha=0.5)
    foot = [f'Parameters of the protagonist\'s training levels (learn = 1), mean per '
            f'{width:g}-step bin and over seeds (thin); bold: Savitzky-Golay filter, window '
            f'{SAVGOL_WINDOW}, order {SAVGOL_ORDER}.']
    for (n, w), algos in sorted(windows.items(), key=lambda kv: -kv[0][0]):
        what = f'window shrunk to {w}' if w else f'too short for order {SAVGOL_ORDER}: bold = thin'
        foot.append(f'{n} bins ({", ".join(sorted(algos))}): {what}.')
    _finish(fig, f'Level parameters throughout training (Figure 2): {env}', entries, foot,
            path)

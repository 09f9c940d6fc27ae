"""The pictures of ms-demo: segmented frames, shape interaction matrices, energy profile, tracks.

Pure numpy + matplotlib (Agg canvas, no pyplot state, no display needed); every function
takes arrays and writes one PNG, so the figures can be made from any window of trajectories,
with or without ROS. Colours are the palette of the markers and debug images
(msg_conversions.markers.object_colour), so an object looks the same everywhere.
"""
from dataclasses import dataclass

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from msg_conversions.markers import object_colour

MISMATCH_COLOUR = (0.9, 0.0, 0.0)
DPI = 110


@dataclass
class FrameView:
    """One frame to draw: grey image (H, W), feature pixels u, v (N,), object ids (-1 = none),
    wrong (N,) bool = label disagrees with the ground truth, title e.g. 'frame 12 (0.40 s)'."""
    image: np.ndarray
    u: np.ndarray
    v: np.ndarray
    labels: np.ndarray
    wrong: np.ndarray
    title: str = ''


def _new_figure(width, height, layout='constrained'):
    fig = Figure(figsize=(width, height), dpi=DPI, layout=layout)
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path):
    fig.savefig(path, dpi=DPI)
    return path


def _truth_strip(ax, truth, label='true object', x0=-0.5):
    """A thin strip above ax: the true object of each column, in the palette (grey = unknown)."""
    truth = np.asarray(truth)
    strip = ax.inset_axes([0.0, 1.01, 1.0, 0.045])
    strip.imshow(np.array([[object_colour(t) for t in truth]]), aspect='auto',
                 interpolation='nearest', extent=(x0, x0 + truth.size, 0, 1))
    strip.set_xlim(x0, x0 + truth.size)
    strip.set_xticks([])
    strip.set_yticks([])
    strip.set_ylabel(label, rotation=0, ha='right', va='center', fontsize=7)
    return strip


def _object_handles(ids, marker='o', prefix='object '):
    return [Line2D([], [], marker=marker, linestyle='', color=object_colour(i),
                   label=prefix + str(i) if i >= 0 else 'unassigned') for i in ids]


def frames_figure(path, frames, suptitle='Segmented frames'):
    """Frames side by side, features in their object's colour, ground-truth mismatches ringed."""
    n = len(frames)
    if n == 0:
        raise ValueError('frames_figure needs at least one frame')
    cols = min(n, 2)
    rows = int(np.ceil(n / cols))
    h, w = frames[0].image.shape[:2]
    fig = _new_figure(4.4 * cols, (4.4 * h / w + 0.55) * rows + 0.8)
    axes = fig.subplots(rows, cols, squeeze=False)
    all_ids = set()
    any_wrong = False
    for ax, fr in zip(axes.ravel(), frames):
        ax.imshow(fr.image, cmap='gray', vmin=0, vmax=255 if fr.image.dtype == np.uint8 else None)
        labels = np.asarray(fr.labels)
        colours = np.array([object_colour(i) for i in labels]).reshape(-1, 3)
        ax.scatter(fr.u, fr.v, s=14, c=colours, edgecolors='white', linewidths=0.4)
        wrong = np.asarray(fr.wrong, dtype=bool)
        if wrong.any():
            any_wrong = True
            ax.scatter(np.asarray(fr.u)[wrong], np.asarray(fr.v)[wrong], s=110, facecolors='none',
                       edgecolors=[MISMATCH_COLOUR], linewidths=1.4)
        n_wrong, n_all = int(wrong.sum()), labels.size
        ax.set_title(f'{fr.title}\n{n_all} features, {n_wrong} wrong', fontsize=9)
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_xlim(0, w)
        ax.set_ylim(h, 0)
        all_ids.update(int(i) for i in labels)
    for ax in axes.ravel()[n:]:
        ax.set_visible(False)
    handles = _object_handles(sorted(all_ids))
    if any_wrong:
        handles.append(Line2D([], [], marker='o', linestyle='', markerfacecolor='none',
                              markeredgecolor=MISMATCH_COLOUR, markersize=9,
                              label='wrong (ground truth)'))
    fig.legend(handles=handles, loc='outside lower center', ncol=len(handles), fontsize=9,
               frameon=False)
    fig.suptitle(suptitle, fontsize=12)
    return _save(fig, path)


def _block_lines(ax, bounds, n, colour='white'):
    for b in np.asarray(bounds)[1:-1]:
        ax.axhline(b - 0.5, color=colour, lw=0.9, ls='--')
        ax.axvline(b - 0.5, color=colour, lw=0.9, ls='--')
    ax.set_xlim(-0.5, n - 0.5)
    ax.set_ylim(n - 0.5, -0.5)


def shape_interaction_figure(path, Q, order, block_bounds, affinity=None, labels=None,
                             truth=None, window_note=''):
    """|Q| unsorted, |Q*| in greedy-sort order with its detected blocks, the sim affinity by label.

    Costeira & Kanade 1998, figs. 11 and 13 (Q = V V^T, eq. 19; sorting, section 4.1).
    truth: optional (N,) true object per trajectory, drawn as a strip above each panel.
    """
    Q = np.abs(np.asarray(Q, dtype=float))
    order = np.asarray(order)
    N = Q.shape[0]
    truth = None if truth is None else np.asarray(truth)
    panels = 3 if affinity is not None else 2
    fig = _new_figure(4.3 * panels, 5.0)
    axes = fig.subplots(1, panels, squeeze=False)[0]
    # A high percentile, not the maximum: the diagonal would wash out the off-diagonal blocks.
    vmax = np.percentile(Q, 99.5) or 1.0
    im = axes[0].imshow(Q, cmap='magma', vmin=0, vmax=vmax, interpolation='nearest')
    axes[0].set_xlim(-0.5, N - 0.5)
    axes[0].set_ylim(N - 0.5, -0.5)
    titles = ['|Q| in tracker order (unsorted)',
              f'|Q*| greedy-sorted, {len(block_bounds) - 1} blocks detected\n'
              '(Costeira-Kanade factorization)']
    axes[1].imshow(Q[np.ix_(order, order)], cmap='magma', vmin=0, vmax=vmax,
                   interpolation='nearest')
    _block_lines(axes[1], block_bounds, N)
    if truth is not None:
        _truth_strip(axes[0], truth)
        _truth_strip(axes[1], truth[order])
    for ax, title in zip(axes[:2], titles):
        ax.set_title(title, fontsize=10, pad=16 if truth is not None else 6)
        ax.set_xlabel('trajectory')
        ax.set_ylabel('trajectory')
    fig.colorbar(im, ax=list(axes[:2]), shrink=0.8, label=r'$|Q_{ij}|$')
    if affinity is not None:
        A = np.asarray(affinity, dtype=float)
        labels = np.asarray(labels)
        # Unassigned (-1) last; within an object the tracker order.
        key = np.where(labels < 0, labels.max() + 1, labels)
        by_label = np.argsort(key, kind='stable')
        sizes = np.bincount(key)
        bounds = np.concatenate([[0], np.cumsum(sizes[sizes > 0])])
        amax = np.percentile(A, 99.5) or 1.0
        im2 = axes[2].imshow(A[np.ix_(by_label, by_label)], cmap='viridis', vmin=0, vmax=amax,
                             interpolation='nearest')
        _block_lines(axes[2], bounds, A.shape[0], colour='red')
        if truth is not None:
            _truth_strip(axes[2], truth[by_label])
        n_obj = int(np.unique(labels[labels >= 0]).size)
        axes[2].set_title(f'sim affinity sorted by its labels, {n_obj} objects\n'
                          '(default method: robust SIM)', fontsize=10,
                          pad=16 if truth is not None else 6)
        axes[2].set_xlabel('trajectory')
        axes[2].set_ylabel('trajectory')
        fig.colorbar(im2, ax=axes[2], shrink=0.8, label='affinity')
    title = f'Shape interaction matrix of {N} trajectories {window_note}'.strip()
    if truth is not None:
        title += '\nstrips: true object of each trajectory'
    fig.suptitle(title, fontsize=12)
    return _save(fig, path)


def energy_profile_figure(path, eps, block_bounds, rank=None, truth_sorted=None):
    """eps*(m), the energy of the top-left m x m corner of the sorted Q*^2, with the blocks.

    Costeira & Kanade 1998, eq. 50 and fig. 16. truth_sorted: optional true object of each
    trajectory in sorted order, drawn as a strip above the plot.
    """
    eps = np.asarray(eps, dtype=float)
    m = np.arange(1, eps.size + 1)
    fig = _new_figure(6.6, 4.3)
    ax = fig.subplots()
    ax.plot(m, eps, color='black', lw=1.8, label=r'$\varepsilon^*(m)$')
    bounds = np.asarray(block_bounds)
    for k, (a, b) in enumerate(zip(bounds[:-1], bounds[1:])):
        # Neutral shades: block k is not output object k.
        ax.axvspan(a + 0.5, b + 0.5, color=('0.82', '0.93')[k % 2], alpha=0.8, lw=0,
                   label=f'detected block {k}: {b - a} trajectories')
    for b in bounds[1:-1]:
        ax.axvline(b + 0.5, color='0.3', ls='--', lw=1.0)
    if rank is not None:
        ax.axhline(rank, color='0.5', ls=':', lw=1.0,
                   label=f'rank of W = {rank} = ' + r'$\varepsilon^*(N)$')
    ax.set_xlim(0.5, eps.size + 0.5)
    ax.set_ylim(0, max(eps.max(), rank or 0) * 1.08)
    ax.set_xlabel('m (trajectories in greedy-sort order)')
    ax.set_ylabel(r'energy $\varepsilon^*(m)$')
    title = ('Energy profile of the sorted shape interaction matrix (C-K eq. 50, fig. 16):\n'
             r'$\varepsilon^*(m) = \sum_{i,j \leq m} (Q^*_{ij})^2$')
    if truth_sorted is not None:
        _truth_strip(ax, truth_sorted, label='truth', x0=0.5)
    ax.set_title(title, fontsize=10, pad=16 if truth_sorted is not None else 6)
    ax.legend(fontsize=8, loc='lower right')
    ax.grid(alpha=0.3)
    return _save(fig, path)


def trajectories_figure(path, X, labels, background=None, title='Feature tracks over the window'):
    """Image-plane tracks (F, N, 2) coloured by object, a dot at the newest position."""
    X = np.asarray(X, dtype=float)
    labels = np.asarray(labels)
    fig = _new_figure(6.4, 5.2)
    ax = fig.subplots()
    if background is not None:
        ax.imshow(background, cmap='gray', vmin=0, vmax=255, alpha=0.45)
        h, w = background.shape[:2]
    else:
        finite = X[np.isfinite(X).all(axis=2)]
        w, h = (finite.max(axis=0) * 1.05) if finite.size else (1.0, 1.0)
    for lab in np.unique(labels):
        sel = labels == lab
        col = object_colour(lab)
        # One NaN-separated polyline per object: one artist, not one per track.
        tracks = np.concatenate([X[:, sel], np.full((1, sel.sum(), 2), np.nan)], axis=0)
        flat = tracks.transpose(1, 0, 2).reshape(-1, 2)
        ax.plot(flat[:, 0], flat[:, 1], color=col, lw=1.0, alpha=0.85)
        ax.scatter(X[-1, sel, 0], X[-1, sel, 1], s=10, color=col)
    ax.set_xlim(0, w)
    ax.set_ylim(h, 0)
    ax.set_xlabel('u (pixels)')
    ax.set_ylabel('v (pixels)')
    ax.set_title(f'{title}: {X.shape[1]} tracks, {X.shape[0]} frames (dot = newest)', fontsize=10)
    counts = {int(i): int((labels == i).sum()) for i in np.unique(labels)}
    handles = [Line2D([], [], color=object_colour(i), lw=2,
                      label=(f'object {i}' if i >= 0 else 'unassigned') + f' ({c})')
               for i, c in counts.items()]
    ax.legend(handles=handles, fontsize=8, loc='upper right')
    return _save(fig, path)


def rotation_figure(path, t, series, title='Rotation since the first frame of the window'):
    """Estimated vs true rotation angle per object over time.

    t: (F,) seconds; series: {object id: (estimated (F,) deg, true (F,) deg or None[, note[,
    true name]])}, note e.g. the degeneracy of the object's shape (Costeira-Kanade section 8).
    """
    t = np.asarray(t, dtype=float)
    fig = _new_figure(6.6, 4.3)
    ax = fig.subplots()
    for obj, entry in sorted(series.items()):
        est, true = entry[0], entry[1]
        note = f' ({entry[2]})' if len(entry) > 2 and entry[2] else ''
        name = f' ({entry[3]})' if len(entry) > 3 and entry[3] else ''
        col = object_colour(obj)
        ax.plot(t, est, color=col, lw=2.0, label=f'object {obj}: estimated{note}')
        if true is not None:
            ax.plot(t, true, color=col, lw=1.4, ls='--', label=f'object {obj}: ground truth{name}')
    ax.set_xlabel('time since the window start (s)')
    ax.set_ylabel(r'rotation angle of $R_f R_0^T$ (degrees)')
    ax.set_title(title, fontsize=10)
    ax.set_xlim(t[0], t[-1])
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc='upper left')
    return _save(fig, path)

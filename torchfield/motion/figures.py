"""Figures of robot tracks (SPEC §9): :func:`tracks_figure` draws the tracks and, with a
schedule, the number of links over time; :func:`plot_tracks` writes it as an image.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from ..io import atomic_write
from ..schedule import Schedule
from .tracks import Trajectories


def _accessible(accessible, n: int) -> np.ndarray:
    if accessible is None:
        return np.zeros(0, dtype=np.int64)
    a = accessible.detach().cpu().numpy() if isinstance(accessible, torch.Tensor) else accessible
    idx = np.asarray(a).reshape(-1)
    if idx.dtype == bool:
        if idx.shape != (n,):
            raise ValueError(f"a boolean accessible mask must have shape ({n},), got {idx.shape}")
        return np.flatnonzero(idx)
    if idx.size and (idx.dtype.kind not in "iuf" or not np.all(idx == np.round(idx))):
        raise ValueError("accessible robots must be integer indices")
    idx = idx.astype(np.int64)
    if idx.size and (idx.min() < 0 or idx.max() >= n):
        raise ValueError(f"accessible indices must lie in 0..{n - 1}")
    return np.unique(idx)


def tracks_figure(trajectories: Trajectories, schedule: Schedule | None = None, accessible=None,
                  *, title: str | None = None):
    """The figure of :func:`plot_tracks`, not written anywhere (SPEC §9).

    Left: each robot's track (a line per robot; start ``o``, end ``s``; accessible robots'
    tracks thicker and their starts circled in red; the area's frame dashed). Right, with a
    ``schedule``: the number of links over time (a step line) and a dotted red mark at each
    switch. Built with matplotlib's object API (no pyplot figure is registered: nothing to
    close, nothing leaks).

    Parameters
    ----------
    trajectories : Trajectories
        The tracks.
    schedule : Schedule, optional
        E.g. :func:`proximity_schedule` of the same tracks (same N).
    accessible : indices or (N,) bool mask, optional
        The accessible robots to highlight.
    title : str, optional
        Figure title.

    Returns
    -------
    matplotlib.figure.Figure
        One axes (tracks) or two (tracks, links over time).

    Raises
    ------
    TypeError, ValueError
        If ``trajectories`` is not Trajectories, the schedule has another N, or ``accessible``
        holds indices outside ``0..N-1``.

    Examples
    --------
    >>> from torchfield.motion import random_waypoint, proximity_schedule, tracks_figure
    >>> tr = random_waypoint(4, speed=0.3, T=2.0, seed=0)
    >>> fig = tracks_figure(tr, proximity_schedule(tr, radius=0.4), accessible=[0])
    >>> len(fig.axes), len(fig.axes[0].lines)  # 4 tracks, starts, ends, the accessible ring
    (2, 7)
    """
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Rectangle
    from matplotlib.ticker import MaxNLocator

    if not isinstance(trajectories, Trajectories):
        raise TypeError(f"trajectories must be Trajectories, got {type(trajectories).__name__}")
    n = trajectories.n
    if schedule is not None:
        if not isinstance(schedule, Schedule):
            raise TypeError(f"schedule must be a Schedule, got {type(schedule).__name__}")
        if schedule.n != n:
            raise ValueError(f"the schedule has N = {schedule.n} robots, the tracks N = {n}")
    acc = _accessible(accessible, n)
    pos = trajectories.positions.numpy()
    fig = Figure(figsize=(9.6, 4.4) if schedule is not None else (5.0, 4.6), layout="constrained")
    axes = fig.subplots(1, 2 if schedule is not None else 1, squeeze=False,
                        width_ratios=[1.0, 1.15] if schedule is not None else None)[0]
    ax = axes[0]
    is_acc = np.zeros(n, dtype=bool)
    is_acc[acc] = True
    for i in range(n):
        ax.plot(pos[:, i, 0], pos[:, i, 1], color=f"C{i % 10}", lw=2.0 if is_acc[i] else 0.9,
                alpha=1.0 if is_acc[i] else 0.75, zorder=3 if is_acc[i] else 2)
    ax.plot(pos[0, :, 0], pos[0, :, 1], "o", color="0.15", ms=4.0, mew=0, zorder=4)
    ax.plot(pos[-1, :, 0], pos[-1, :, 1], "s", mfc="w", mec="0.15", ms=4.0, mew=1.0, zorder=4)
    handles = [Line2D([], [], color="0.4", lw=0.9, label="track"),
               Line2D([], [], marker="o", ls="none", color="0.15", ms=4.0, mew=0,
                      label="start (t = 0)"),
               Line2D([], [], marker="s", ls="none", mfc="w", mec="0.15", ms=4.0,
                      label=f"end (t = {trajectories.duration:g} s)")]
    if len(acc):
        ring = {"marker": "o", "ls": "none", "mfc": "none", "mec": "C3", "mew": 1.4, "ms": 10.0}
        ax.plot(pos[0, acc, 0], pos[0, acc, 1], clip_on=False, zorder=5, **ring)
        handles.append(Line2D([], [], label=f"accessible robots (k = {len(acc)})", **ring))
    if trajectories.area is not None:
        W, H = trajectories.area
        ax.add_patch(Rectangle((0.0, 0.0), W, H, fc="none", ec="0.55", lw=0.8, ls="--", zorder=1))
        pad = 0.03 * max(W, H)
        ax.set_xlim(-pad, W + pad)
        ax.set_ylim(-pad, H + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    ax.set_title(f"tracks of {n} robot{'s' if n != 1 else ''}")
    if schedule is not None:
        bx = axes[1]
        end = max(trajectories.duration, schedule.times[-1])
        counts = [net.num_edges for net in schedule.networks]
        bx.step([*schedule.times, end], [*counts, counts[-1]], where="post", color="C0", lw=1.2)
        switches = [tau for tau, a, b in zip(schedule.times[1:], schedule.networks,
                                             schedule.networks[1:]) if a is not b]
        bx.vlines(switches, 0.0, 1.0, transform=bx.get_xaxis_transform(), colors="C3", lw=0.7,
                  ls=":", alpha=0.7)
        bx.set_xlim(0.0, end if end > 0 else 1.0)
        bx.set_ylim(0.0, max(counts) * 1.1 + 1.0)
        bx.yaxis.set_major_locator(MaxNLocator(integer=True))
        bx.set_xlabel("time t (s)")
        bx.set_ylabel("number of links")
        bx.set_title(f"links over time ({len(switches)} switch{'es' if len(switches) != 1 else ''})")
        handles += [Line2D([], [], color="C0", lw=1.2, label="links"),
                    Line2D([], [], color="C3", lw=0.7, ls=":", label="switch")]
    fig.legend(handles=handles, loc="outside lower center", ncols=min(len(handles), 4),
               frameon=False)
    if title:
        fig.suptitle(title)
    return fig


def plot_tracks(trajectories: Trajectories, path, schedule: Schedule | None = None,
                accessible=None, *, title: str | None = None) -> Path:
    """Robot tracks (and, with a schedule, the links over time) written as a PNG (SPEC §9).

    Parameters
    ----------
    trajectories, schedule, accessible, title
        As :func:`tracks_figure`.
    path : str or Path
        Where the image goes (parent folders are created; written atomically; the format
        follows the suffix, PNG without one).

    Returns
    -------
    Path
        ``path``.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> from torchfield.motion import lawnmower, plot_tracks
    >>> out = plot_tracks(lawnmower(3, 0.5, 4.0), pathlib.Path(tempfile.mkdtemp()) / "t.png")
    >>> out.read_bytes()[:4]
    b'\\x89PNG'
    """
    fig = tracks_figure(trajectories, schedule, accessible, title=title)
    path = Path(path)
    return atomic_write(path, lambda f: fig.savefig(f, dpi=110,
                                                    format=path.suffix.lstrip(".") or "png"))

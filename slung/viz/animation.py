"""Animation of a flight (GIF via Pillow, MP4 via ffmpeg), written atomically."""

from __future__ import annotations

import os
import shutil
from typing import Mapping

import numpy as np
from matplotlib.figure import Figure

from dynamics.errors import InvalidInputError
from slung.io.atomic import atomic_target, replace_atomically

from .dashboard import (
    ANIMATION_FORMATS,
    LOAD_COLOR,
    QUAD_COLOR,
    _arr,
    _draw_sphere,
    _obstacle_list,
    _set_equal_3d,
    draw_vehicle,
)

__all__ = ["animate"]


def animate(samples: Mapping, path, fps: int = 25, *, speed: float = 1.0, obstacles=None,
            arm_length: float = 0.15, dpi: int = 80, trail: bool = True,
            figsize=(6.0, 5.0), max_frames: int = 2000, title: str | None = None) -> str:
    """Animate the flight and write it to ``path`` (GIF via Pillow, MP4 via ffmpeg).

    Frame ``k`` shows the sample nearest to ``t0 + k speed / fps``; the last frame is the final
    sample.  The file is written atomically (temporary file in the same directory, renamed).

    Parameters
    ----------
    samples : mapping
        ``t``, ``xL``, ``xQ``, ``R`` (see module docstring).
    path : str or PathLike
        Output file, ``.gif`` or ``.mp4`` (the latter needs ``ffmpeg`` on PATH).
    fps : int
        Frames per second of the output (1..120).
    speed : float
        Playback speed (1 = real time, 2 = twice as fast), > 0.
    max_frames : int
        Upper bound on the frame count (error when exceeded: lower fps or raise speed).

    Returns
    -------
    str
        ``path``.

    Raises
    ------
    InvalidInputError
        Unknown suffix, ffmpeg missing for ``.mp4``, bad fps/speed, malformed samples.
    """
    from matplotlib.animation import FFMpegWriter, FuncAnimation, PillowWriter

    path = os.fspath(path)
    suffix = os.path.splitext(path)[1].lower()
    if suffix not in ANIMATION_FORMATS:
        raise InvalidInputError(f"animation output must end in one of "
                                f"{', '.join(ANIMATION_FORMATS)}, got {path!r}")
    if suffix == ".mp4" and shutil.which("ffmpeg") is None:
        raise InvalidInputError("writing .mp4 needs ffmpeg, which is not on PATH; "
                                "write a .gif instead")
    if isinstance(fps, bool) or int(fps) != fps or not 1 <= fps <= 120:
        raise InvalidInputError(f"fps must be an integer in 1..120, got {fps!r}")
    if not (np.isfinite(speed) and speed > 0):
        raise InvalidInputError(f"speed must be > 0, got {speed!r}")
    t = np.asarray(samples["t"], dtype=float).ravel()
    xL = _arr(samples, "xL", (3,))
    xQ = _arr(samples, "xQ", (3,))
    R = _arr(samples, "R", (3, 3))
    if t.size < 2 or not (len(xL) == len(xQ) == len(R) == t.size):
        raise InvalidInputError("animation needs at least 2 samples with matching rows")
    n_frames = int(np.floor((t[-1] - t[0]) * fps / speed)) + 1
    if n_frames > max_frames:
        raise InvalidInputError(f"{n_frames} frames exceed max_frames={max_frames}; lower fps "
                                f"or raise speed")
    tf = np.minimum(t[0] + np.arange(n_frames) * speed / fps, t[-1])
    idx = np.clip(np.searchsorted(t, tf), 0, t.size - 1)
    left = np.clip(idx - 1, 0, t.size - 1)
    idx = np.where(np.abs(t[left] - tf) <= np.abs(t[idx] - tf), left, idx)
    if idx[-1] != t.size - 1:
        idx = np.append(idx, t.size - 1)

    fig = Figure(figsize=figsize, dpi=dpi)
    ax = fig.add_subplot(projection="3d")
    pts = [xL, xQ + arm_length, xQ - arm_length]
    for c, r in _obstacle_list(obstacles):
        _draw_sphere(ax, c, r)
        pts.append(np.stack([c - r, c + r]))
    ax.plot(xL[:, 0], xL[:, 1], xL[:, 2], color=LOAD_COLOR, lw=0.6, alpha=0.3)
    ax.plot(xQ[:, 0], xQ[:, 1], xQ[:, 2], color=QUAD_COLOR, lw=0.6, alpha=0.3)
    _set_equal_3d(ax, np.concatenate(pts))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    trail_L, = ax.plot([], [], [], color=LOAD_COLOR, lw=1.5)
    trail_Q, = ax.plot([], [], [], color=QUAD_COLOR, lw=1.2)
    text = ax.text2D(0.02, 0.95, "", transform=ax.transAxes)
    if title:
        ax.set_title(title)
    current: list = []

    def update(k):
        i = int(idx[k])
        for a in current:
            a.remove()
        current.clear()
        current.extend(draw_vehicle(ax, xQ[i], R[i], xL[i], arm_length=arm_length))
        if trail:
            trail_L.set_data_3d(xL[: i + 1, 0], xL[: i + 1, 1], xL[: i + 1, 2])
            trail_Q.set_data_3d(xQ[: i + 1, 0], xQ[: i + 1, 1], xQ[: i + 1, 2])
        text.set_text(f"t = {t[i]:.2f} s")
        return current + [trail_L, trail_Q, text]

    anim = FuncAnimation(fig, update, frames=len(idx), blit=False)
    writer = PillowWriter(fps=int(fps)) if suffix == ".gif" else FFMpegWriter(fps=int(fps))
    path, tmp = atomic_target(path)
    try:
        anim.save(tmp, writer=writer, dpi=dpi)
        replace_atomically(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path

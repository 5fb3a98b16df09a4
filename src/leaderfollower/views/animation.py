"""Animations of a run's formation: MP4 (imageio-ffmpeg's bundled ffmpeg) or GIF (Pillow).

Frames are taken every ``speed / fps`` simulated seconds from t = 0 to the final time inclusive,
the states interpolated linearly between the result's samples. Each frame shows every robot as a
triangle along its heading in its own colour (:func:`leaderfollower.views.style.robot_colors`), its
trail over the last ``trail`` seconds, a thin grey line to its leader (the tree), the place where
it should be (its leader's position minus its offset, eq. (5)) as a hollow circle, the reference
vehicle as a hollow black triangle, the time and the largest ``|e_i|``; the axes are fixed over
the whole run, with equal aspect.

Only the moving parts are redrawn on each frame (the axes, grid and labels are rendered once and
restored from a copy), so a frame costs a few milliseconds. Everything works from a
:class:`~leaderfollower.engine.results.Result` alone, whichever controller produced it: the offsets
are recovered from the recorded errors ``e`` (they are constant by definition).
"""

from __future__ import annotations

import math
import os
import shutil
import sys
import tempfile
import warnings
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure as MplFigure
from matplotlib.font_manager import FontProperties, findfont
from matplotlib.patches import Polygon
from PIL import Image, ImageDraw, ImageFont

from leaderfollower.engine.outputs import atomic_write
from leaderfollower.engine.results import Result
from leaderfollower.views.style import LINK_COLOR, REFERENCE_COLOR, robot_colors

FORMATS = (".gif", ".mp4")
MIN_SIZE = 64
DPI = 100


def frame_times(t_start: float, t_final: float, fps: float, speed: float) -> np.ndarray:
    """One frame every ``speed / fps`` simulated seconds from ``t_start`` to ``t_final`` inclusive.

    A final time that is not on the grid gets a last, shorter step, so the last frame always shows
    the end of the run.
    """
    step = speed / fps
    span = max(float(t_final) - float(t_start), 0.0)
    count = math.floor(span / step * (1 + 1e-12) + 1e-9)
    times = t_start + step * np.arange(count + 1)
    if span - count * step > 1e-9 * max(1.0, span):
        times = np.append(times, t_final)
    return times


def _unwrap(theta: np.ndarray) -> np.ndarray:
    finite = np.isfinite(theta)
    if finite.all():
        return np.unwrap(theta, axis=0)
    return theta


def _interpolate(t: np.ndarray, values: np.ndarray, times: np.ndarray) -> np.ndarray:
    """Linear interpolation of each column of ``values`` (T, ...) at ``times``."""
    flat = values.reshape(values.shape[0], -1)
    out = np.empty((times.size, flat.shape[1]))
    for j in range(flat.shape[1]):
        out[:, j] = np.interp(times, t, flat[:, j])
    return out.reshape(times.size, *values.shape[1:])


def recorded_offsets(result: Result) -> np.ndarray:
    """Each robot's offset ``(d_x, d_y)`` recovered from the recorded errors, shape (N, 2).

    Eq. (5) gives ``p = R(θ) (e_x, e_y)`` with ``p = leader - position - d``; ``d`` is constant, so
    the median over the samples is taken (robust to a sample lost to a diverging run).
    """
    from leaderfollower.views.plots import leader_indices  # noqa: PLC0415 (avoids a cycle at import)

    x, y, theta = (np.asarray(a, dtype=float) for a in (result.x, result.y, result.theta))
    e = np.asarray(result.e, dtype=float)
    leaders = leader_indices(result)
    ref = np.asarray(result.reference, dtype=float)
    leader_x = np.where(leaders[None, :] >= 0, x[:, np.maximum(leaders, 0)], ref[:, 0:1])
    leader_y = np.where(leaders[None, :] >= 0, y[:, np.maximum(leaders, 0)], ref[:, 1:2])
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a robot without one finite sample: offset 0
        c, s = np.cos(theta), np.sin(theta)
        p_x = c * e[..., 1] - s * e[..., 2]
        p_y = s * e[..., 1] + c * e[..., 2]
        d = np.stack([leader_x - x - p_x, leader_y - y - p_y], axis=-1)
        offsets = np.nanmedian(np.where(np.isfinite(d), d, np.nan), axis=0)
    return np.where(np.isfinite(offsets), offsets, 0.0)


@dataclass(frozen=True)
class Formation:
    """The run's poses resampled for drawing: robots, reference, leaders' indices, desired places."""

    t: np.ndarray  # (T,) result samples
    x: np.ndarray  # (T, N)
    y: np.ndarray
    theta: np.ndarray
    reference: np.ndarray  # (T, 3)
    error: np.ndarray  # (T,) max_i |e_i|
    leaders: np.ndarray  # (N,), -1 for the reference
    offsets: np.ndarray  # (N, 2)
    names: tuple[str, ...]

    @classmethod
    def of(cls, result: Result) -> Formation:
        from leaderfollower.views.plots import leader_indices  # noqa: PLC0415

        error = np.asarray(result.error_norm, dtype=float)
        with np.errstate(all="ignore"):
            largest = np.where(np.isfinite(error).any(axis=1), np.nanmax(np.where(np.isfinite(error), error, np.nan),
                                                                         axis=1, initial=-np.inf), np.nan)  # fmt: skip
        return cls(
            t=np.asarray(result.t, dtype=float),
            x=np.asarray(result.x, dtype=float),
            y=np.asarray(result.y, dtype=float),
            theta=_unwrap(np.asarray(result.theta, dtype=float)),
            reference=np.asarray(result.reference, dtype=float)[:, :3],
            error=largest,
            leaders=leader_indices(result),
            offsets=recorded_offsets(result),
            names=tuple(str(name) for name in result.names.tolist()),
        )

    @property
    def robots(self) -> int:
        return self.x.shape[1]

    def at(self, time: float) -> dict[str, np.ndarray]:
        """Poses at ``time`` (interpolated): ``x, y, theta`` (N,), ``reference`` (3,), ``place`` (N, 2),
        ``leader`` (N, 2) and ``error`` (a float)."""
        times = np.array([time])
        x = _interpolate(self.t, self.x, times)[0]
        y = _interpolate(self.t, self.y, times)[0]
        theta = _interpolate(self.t, self.theta, times)[0]
        reference = _interpolate(self.t, self.reference, times)[0]
        error = float(_interpolate(self.t, self.error, times)[0])
        return self._complete(x, y, theta, reference, error)

    def _complete(self, x, y, theta, reference, error) -> dict[str, np.ndarray]:
        has_leader = self.leaders >= 0
        leader_x = np.where(has_leader, x[np.maximum(self.leaders, 0)], reference[0])
        leader_y = np.where(has_leader, y[np.maximum(self.leaders, 0)], reference[1])
        leader = np.stack([leader_x, leader_y], axis=-1)
        return {
            "x": x, "y": y, "theta": theta, "reference": reference, "leader": leader,
            "place": leader - self.offsets, "error": error,
        }  # fmt: skip

    def bounds(self) -> tuple[float, float, float, float]:
        """A square window (x0, x1, y0, y1) holding every position and place of the run, with margin."""
        places_x = np.where(self.leaders[None, :] >= 0, self.x[:, np.maximum(self.leaders, 0)],
                            self.reference[:, 0:1]) - self.offsets[None, :, 0]  # fmt: skip
        places_y = np.where(self.leaders[None, :] >= 0, self.y[:, np.maximum(self.leaders, 0)],
                            self.reference[:, 1:2]) - self.offsets[None, :, 1]  # fmt: skip
        xs = np.concatenate([self.x.ravel(), self.reference[:, 0], places_x.ravel()])
        ys = np.concatenate([self.y.ravel(), self.reference[:, 1], places_y.ravel()])
        ok = np.isfinite(xs) & np.isfinite(ys)
        if not ok.any():
            return -1.0, 1.0, -1.0, 1.0
        x0, x1, y0, y1 = xs[ok].min(), xs[ok].max(), ys[ok].min(), ys[ok].max()
        half = 0.5 * max(x1 - x0, y1 - y0, 1.0) * 1.08
        cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
        return cx - half, cx + half, cy - half, cy + half


def _triangle(x: float, y: float, heading: float, size: float) -> np.ndarray:
    c, s = math.cos(heading), math.sin(heading)
    half = 0.4 * size
    back_x, back_y = x - 0.6 * size * c, y - 0.6 * size * s
    return np.array([
        [x + size * c, y + size * s],
        [back_x - half * s, back_y + half * c],
        [back_x + half * s, back_y - half * c],
    ])  # fmt: skip


class FrameDrawer:
    """Draws frames of a :class:`Formation` on a square Agg canvas of ``size`` pixels.

    The static part (axes, grid, labels) is rendered once; :meth:`draw` restores it and draws the
    moving artists, and returns the frame as an (size, size, 4) ``uint8`` RGBA array.
    """

    def __init__(self, formation: Formation, *, size: int = 800, trail: float = 10.0, title: str = "") -> None:
        self.formation = formation
        self.trail = float(trail)
        self.size = int(size)
        self.colors = robot_colors(formation.robots)
        inches = self.size / DPI
        self.figure = MplFigure(figsize=(inches, inches), dpi=DPI)
        self.canvas = FigureCanvasAgg(self.figure)
        scale = self.size / 800
        font = max(6.0, 10.0 * scale)
        ax = self.figure.add_axes((0.1, 0.08, 0.86, 0.86))
        x0, x1, y0, y1 = formation.bounds()
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("x [m]", fontsize=font)
        ax.set_ylabel("y [m]", fontsize=font)
        ax.tick_params(labelsize=0.9 * font)
        ax.grid(True, alpha=0.3)
        if title:
            ax.set_title(title, fontsize=font)
        self.ax = ax
        body = 0.022 * (x1 - x0)
        self.body = body
        line = max(0.6, 1.6 * scale)
        self.links = LineCollection([], colors=LINK_COLOR, linewidths=0.6 * line, zorder=2, animated=True)
        ax.add_collection(self.links)
        self.trails = [ax.plot([], [], color=c, linewidth=line, alpha=0.7, zorder=3, animated=True)[0]
                       for c in self.colors]  # fmt: skip
        self.reference_trail = ax.plot([], [], "--", color=REFERENCE_COLOR, linewidth=0.8 * line, zorder=3,
                                       animated=True)[0]  # fmt: skip
        self.places = ax.scatter(np.zeros(formation.robots), np.zeros(formation.robots), s=(14 * scale) ** 2,
                                 facecolors="none", edgecolors=self.colors, linewidths=line, zorder=4,
                                 animated=True)  # fmt: skip
        self.bodies = [Polygon(np.zeros((3, 2)), closed=True, facecolor=c, edgecolor="k", linewidth=0.5 * line,
                               zorder=6, animated=True) for c in self.colors]  # fmt: skip
        for patch in self.bodies:
            ax.add_patch(patch)
        self.reference_body = Polygon(np.zeros((3, 2)), closed=True, facecolor="none", edgecolor=REFERENCE_COLOR,
                                      linewidth=line, zorder=7, animated=True)  # fmt: skip
        ax.add_patch(self.reference_body)
        # The time stamp is drawn by Pillow on the finished frame: Matplotlib's text layout would cost
        # half of each frame.
        self.stamp_font = ImageFont.truetype(findfont(FontProperties(family="monospace")), round(font * DPI / 72))
        self.stamp_at = (int(ax.bbox.x0) + 6, int(self.size - ax.bbox.y1) + 6)
        self.canvas.draw()
        self.background = self.canvas.copy_from_bbox(self.figure.bbox)
        self.decimals = 2

    def pixel(self, x: float, y: float) -> tuple[int, int]:
        """(row, column) of the pixel under the world point (x, y) in a frame from :meth:`draw`."""
        px, py = self.ax.transData.transform((x, y))
        return int(round(self.size - py - 0.5)), int(round(px - 0.5))

    def draw(self, time: float) -> np.ndarray:
        """The frame at simulated ``time`` as an RGBA array (size, size, 4), opaque."""
        f = self.formation
        pose = f.at(time)
        start = np.searchsorted(f.t, time - self.trail, side="left")
        stop = np.searchsorted(f.t, time, side="right")
        for i, line in enumerate(self.trails):
            line.set_data(np.append(f.x[start:stop, i], pose["x"][i]), np.append(f.y[start:stop, i], pose["y"][i]))
        self.reference_trail.set_data(np.append(f.reference[start:stop, 0], pose["reference"][0]),
                                      np.append(f.reference[start:stop, 1], pose["reference"][1]))  # fmt: skip
        here = np.stack([pose["x"], pose["y"]], axis=-1)
        self.links.set_segments(np.stack([here, pose["leader"]], axis=1))
        self.places.set_offsets(pose["place"])
        for i, patch in enumerate(self.bodies):
            patch.set_xy(_triangle(pose["x"][i], pose["y"][i], pose["theta"][i], self.body))
        r = pose["reference"]
        self.reference_body.set_xy(_triangle(r[0], r[1], r[2], 1.2 * self.body))
        error = pose["error"]
        self.canvas.restore_region(self.background)
        for artist in (self.links, *self.trails, self.reference_trail, self.places, *self.bodies,
                       self.reference_body):  # fmt: skip
            self.ax.draw_artist(artist)
        picture = Image.frombuffer("RGBA", (self.size, self.size), self.canvas.buffer_rgba(), "raw", "RGBA", 0, 1)
        picture = picture.copy()  # the canvas's buffer is reused by the next frame
        pen = ImageDraw.Draw(picture)
        text = f"t = {time:.{self.decimals}f} s\nmax |e_i| = {error:.2e}"
        box = pen.multiline_textbbox(self.stamp_at, text, font=self.stamp_font)
        pen.rectangle((box[0] - 3, box[1] - 3, box[2] + 3, box[3] + 3), fill=(255, 255, 255, 255))
        pen.multiline_text(self.stamp_at, text, font=self.stamp_font, fill=(0, 0, 0, 255))
        return np.asarray(picture)

    def close(self) -> None:
        self.figure.clear()


def _decimals(step: float) -> int:
    """Decimals that tell consecutive frame times apart."""
    return min(6, max(0, math.ceil(-math.log10(step) - 1e-9))) if step < 1 else 0


def frames(result: Result, times: np.ndarray, *, size: int, trail: float) -> Iterator[np.ndarray]:
    """The RGBA frames of ``result`` at ``times``."""
    drawer = FrameDrawer(Formation.of(result), size=size, trail=trail,
                         title=f"{result.scenario_name} ({result.controller})")  # fmt: skip
    if times.size > 1:
        drawer.decimals = _decimals(float(np.min(np.diff(times))))
    try:
        for time in times:
            yield drawer.draw(float(time))
    finally:
        drawer.close()


def check_options(path: Path, fps: float, speed: float, trail: float, size: int) -> None:
    """Raise ValueError with a one-line reason for options that cannot make an animation."""
    if path.suffix.lower() not in FORMATS:
        raise ValueError(f"--out: expected a file name ending in .gif or .mp4, got {path.name!r}")
    for name, value in (("--fps", fps), ("--speed", speed)):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name}: expected a positive number, got {value}")
    if not (math.isfinite(trail) and trail >= 0):
        raise ValueError(f"--trail: expected a number of seconds >= 0, got {trail}")
    if size < MIN_SIZE or size > 4096:
        raise ValueError(f"--size: expected a whole number of pixels from {MIN_SIZE} to 4096, got {size}")


def write_animation(
    result: Result,
    path: str | os.PathLike[str],
    *,
    fps: float = 20.0,
    speed: float = 5.0,
    trail: float = 10.0,
    size: int = 800,
    progress: bool = True,
) -> int:
    """Write the animation of ``result`` to ``path`` (``.mp4`` or ``.gif``) and return its frame count.

    The file appears complete or not at all (it is written under a temporary name and renamed; an
    interrupted or failed write leaves nothing). ``size`` is rounded down to an even number of
    pixels (H.264 needs it). A progress bar goes to stderr when ``progress``.
    """
    from tqdm import tqdm  # noqa: PLC0415

    path = Path(path)
    size = int(size) - int(size) % 2
    check_options(path, fps, speed, trail, size)
    t = np.asarray(result.t, dtype=float)
    finite = t[np.isfinite(t)]
    times = frame_times(float(finite[0]), float(finite[-1]), fps, speed) if finite.size else np.zeros(1)
    bar = tqdm(total=times.size, desc=f"animate {path.name}", unit="frame", file=sys.stderr, disable=not progress,
               leave=False)  # fmt: skip
    # encoded in a private scratch folder (ffmpeg writes a file of its own), then copied into place
    # by engine.outputs: never a fixed temporary name in the output folder, never through a symlink
    with tempfile.TemporaryDirectory(prefix="leaderfollower-animation-") as scratch:
        partial = Path(scratch) / f"animation{path.suffix.lower()}"
        try:
            images = frames(result, times, size=size, trail=trail)
            if path.suffix.lower() == ".mp4":
                encode_mp4(partial, images, size, fps, bar)
            else:
                _write_gif(partial, images, fps, bar)
        finally:
            bar.close()
        with open(partial, "rb") as encoded:
            atomic_write(path, lambda stream: shutil.copyfileobj(encoded, stream))
    return int(times.size)


def encode_mp4(path: Path, images: Iterator[np.ndarray], size: int, fps: float, bar) -> None:
    """Encode square RGBA frames of ``size`` pixels into an H.264 MP4 at ``path`` (bundled ffmpeg)."""
    import imageio_ffmpeg  # noqa: PLC0415

    writer = imageio_ffmpeg.write_frames(str(path), (size, size), fps=fps, codec="libx264", pix_fmt_in="rgba",
                                         pix_fmt_out="yuv420p",
                                         macro_block_size=2, quality=7, ffmpeg_log_level="error")  # fmt: skip
    writer.send(None)
    try:
        for image in images:
            writer.send(image)
            bar.update()
    finally:
        writer.close()


def _write_gif(path: Path, images: Iterator[np.ndarray], fps: float, bar) -> None:
    """All frames share the first frame's 256-colour palette (the robots' colours are all in it)."""
    from PIL import Image  # noqa: PLC0415

    palette = None
    pictures = []
    for image in images:
        picture = Image.fromarray(image).convert("RGB")
        if palette is None:
            palette = picture.quantize(colors=256, method=Image.Quantize.MEDIANCUT)
        pictures.append(picture.quantize(palette=palette, dither=Image.Dither.NONE))
        bar.update()
    duration = max(20, int(round(1000.0 / fps / 10.0)) * 10)  # GIF delays are whole hundredths of a second
    pictures[0].save(path, format="GIF", save_all=True, append_images=pictures[1:], duration=duration, loop=0,
                     optimize=False, disposal=1)  # fmt: skip


RUN_ANIMATION_FRAMES = 81
RUN_ANIMATION_FPS = 10.0
RUN_ANIMATION_SIZE = 360


def write_run_animation(result: Result, path: str | os.PathLike[str]) -> int:
    """The short GIF that ``run`` and ``reproduce`` write: at most ``RUN_ANIMATION_FRAMES`` frames of
    ``RUN_ANIMATION_SIZE`` pixels over the whole run, at ``RUN_ANIMATION_FPS``, no progress bar."""
    t = np.asarray(result.t, dtype=float)
    finite = t[np.isfinite(t)]
    span = float(finite[-1] - finite[0]) if finite.size > 1 else 0.0
    step = span / (RUN_ANIMATION_FRAMES - 1) if span > 0 else 1.0
    return write_animation(result, path, fps=RUN_ANIMATION_FPS, speed=step * RUN_ANIMATION_FPS, trail=10.0,
                           size=RUN_ANIMATION_SIZE, progress=False)  # fmt: skip

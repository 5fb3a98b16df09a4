"""Views of a MuJoCo run next to the ideal model's run of the same scenario: paths and ``|e_i|``
overlaid, the distance between the two over time, and a rendered video (headless).

The ideal run is the sampled-data loop of the same scenario (:mod:`leaderfollower.engine.sampled`),
so the two differ only by what MuJoCo adds: contacts, rolling and the bodies' full dynamics.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.colors import to_rgb
from matplotlib.figure import Figure as MplFigure

from leaderfollower.engine.outputs import atomic_write
from leaderfollower.engine.results import Result
from leaderfollower.robot.mujoco_loop import MujocoRun, deviation
from leaderfollower.views.animation import encode_mp4
from leaderfollower.views.plots import DPI, LOG_FLOOR, PNG_COMPRESSION, Figure
from leaderfollower.views.style import REFERENCE_COLOR, robot_colors

COMPARISON = "mujoco_vs_ideal.png"
DEVIATION = "mujoco_deviation.png"
VIDEO_SIZE = 480  # pixels, square (within MuJoCo's default offscreen buffer of 640 x 480)


def _save(fig: MplFigure, path: Path) -> None:
    try:
        atomic_write(
            path,
            lambda stream: fig.savefig(stream, dpi=DPI, format="png", pil_kwargs={"compress_level": PNG_COMPRESSION}),
        )
    finally:
        fig.clear()


READINGS = {"wheels": "wheel coordinates", "body": "body coordinates (the paper's reading)"}


def _title(mujoco: Result) -> str:
    reading = READINGS.get(mujoco.coordinates, mujoco.coordinates)
    return f"{mujoco.scenario_name}: {mujoco.controller} law, {reading}"


def comparison_figure(mujoco: Result, ideal: Result, path: Path) -> Figure:
    """Paths in the plane (MuJoCo solid, ideal dashed) and ``|e_i|`` of both over time."""
    fig = MplFigure(figsize=(11.0, 4.6), dpi=DPI)
    colors = robot_colors(len(mujoco.names))
    paths = fig.add_axes((0.06, 0.12, 0.4, 0.76))
    errors = fig.add_axes((0.56, 0.12, 0.3, 0.76))
    paths.plot(ideal.reference[:, 0], ideal.reference[:, 1], "--", color=REFERENCE_COLOR, lw=1.0, label="reference")
    for i, name in enumerate(mujoco.names.tolist()):
        paths.plot(mujoco.x[:, i], mujoco.y[:, i], color=colors[i], lw=1.2, label=f"{name} MuJoCo")
        paths.plot(ideal.x[:, i], ideal.y[:, i], ":", color=colors[i], lw=1.2)
        paths.plot(mujoco.x[0, i], mujoco.y[0, i], "o", color=colors[i], ms=4, mec="k", mew=0.4)
        errors.semilogy(mujoco.t, np.maximum(mujoco.error_norm[:, i], LOG_FLOOR), color=colors[i], lw=1.1, label=name)
        errors.semilogy(ideal.t, np.maximum(ideal.error_norm[:, i], LOG_FLOOR), ":", color=colors[i], lw=1.1)
    paths.set_aspect("equal", adjustable="datalim")
    paths.set_xlabel("x [m]")
    paths.set_ylabel("y [m]")
    paths.grid(True, alpha=0.3)
    paths.set_title("paths: MuJoCo (solid), ideal model (dotted)", fontsize="small")
    errors.axhline(mujoco.settle_tolerance, color="0.5", lw=0.8, ls="--")
    errors.set_xlabel("t [s]")
    errors.set_ylabel("|e_i|")
    errors.grid(True, alpha=0.3)
    errors.set_title("formation errors: MuJoCo (solid), ideal (dotted)", fontsize="small")
    errors.legend(fontsize="small", loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0)
    fig.suptitle(_title(mujoco), fontsize="medium")
    _save(fig, path)
    return Figure(path.name, f"{_title(mujoco)}: the MuJoCo run over the ideal wheel model's run (same rate, limit)")


def deviation_figure(mujoco: Result, ideal: Result, path: Path) -> Figure:
    """Distance between each robot in MuJoCo and in the ideal run, and the rolling check's worst
    violation per robot (from the run's ``physics`` record)."""
    distance = deviation(mujoco, ideal)
    fig = MplFigure(figsize=(7.6, 3.8), dpi=DPI)
    ax = fig.add_axes((0.11, 0.14, 0.66, 0.74))
    colors = robot_colors(len(mujoco.names))
    rows = {row["name"]: row for row in (mujoco.physics or {}).get("robots", [])}
    for i, name in enumerate(mujoco.names.tolist()):
        worst = rows.get(name, {}).get("max_rolling_violation")
        label = name if worst is None else f"{name} (slip ≤ {worst:.1e} m/s)"
        ax.semilogy(mujoco.t, np.maximum(distance[:, i], LOG_FLOOR), color=colors[i], lw=1.1, label=label)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("distance to the ideal run [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="x-small", loc="upper left", bbox_to_anchor=(1.02, 1.0), borderaxespad=0)
    fig.suptitle(f"{_title(mujoco)}: MuJoCo minus ideal model", fontsize="medium")
    _save(fig, path)
    worst = float(np.nanmax(distance)) if np.isfinite(distance).any() else float("nan")
    return Figure(path.name, f"{_title(mujoco)}: how far each MuJoCo robot is from its ideal self (max {worst:.3g} m)")


def write_video(run: MujocoRun, path: str | os.PathLike[str], *, size: int = VIDEO_SIZE, progress: bool = True) -> int:
    """Render the run's recorded frames headless (``MUJOCO_GL=egl`` unless set) into an MP4 at
    the run's real-time speed; the file appears complete or not at all. Returns the frame count."""
    from tqdm import tqdm  # noqa: PLC0415

    from leaderfollower.robot.mujoco_model import load_mujoco  # noqa: PLC0415

    mujoco = load_mujoco()
    model = mujoco.MjModel.from_xml_string(run.xml)
    data = mujoco.MjData(model)
    for name, color in zip(run.names, robot_colors(len(run.names)), strict=True):  # the figures' colours
        deck = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{name}_deck")
        if deck >= 0:
            model.geom_matid[deck] = -1
            model.geom_rgba[deck] = (*to_rgb(color), 1.0)
    size = int(size) - int(size) % 2
    renderer = mujoco.Renderer(model, size, size)
    camera = mujoco.MjvCamera()
    camera.elevation, camera.azimuth = -55.0, 90.0
    spread = _spread(run)
    fps = 1.0 / float(np.median(np.diff(run.frame_times))) if run.frame_times.size > 1 else 30.0
    path = Path(path)
    bar = tqdm(total=len(run.frames), desc=f"render {path.name}", unit="frame", file=sys.stderr, disable=not progress,
               leave=False)  # fmt: skip

    def images():
        for qpos in run.frames:
            data.qpos[:] = qpos
            mujoco.mj_forward(model, data)
            camera.lookat[:] = _centre(run, qpos)
            camera.distance = spread
            renderer.update_scene(data, camera)
            rgb = renderer.render()
            yield np.concatenate([rgb, np.full((*rgb.shape[:2], 1), 255, dtype=np.uint8)], axis=2)

    try:
        with tempfile.TemporaryDirectory(prefix="leaderfollower-mujoco-") as scratch:
            partial = Path(scratch) / "video.mp4"
            encode_mp4(partial, images(), size, fps, bar)
            with open(partial, "rb") as encoded:
                atomic_write(path, lambda stream: shutil.copyfileobj(encoded, stream))
    finally:
        bar.close()
        renderer.close()
    return len(run.frames)


def _positions(run: MujocoRun, qpos: np.ndarray) -> np.ndarray:
    """The free joints' positions (x, y, z) of every robot in one qpos vector."""
    return np.array([qpos[a : a + 3] for a in run.free_joint_addresses])


def _centre(run: MujocoRun, qpos: np.ndarray) -> np.ndarray:
    return _positions(run, qpos).mean(axis=0)


def _spread(run: MujocoRun) -> float:
    """A camera distance that keeps every robot in view over the whole run."""
    widest = 0.0
    for qpos in run.frames:
        points = _positions(run, qpos)[:, :2]
        widest = max(widest, float(np.ptp(points, axis=0).max()))
    return 1.6 * widest + 4.0


PHYSICS_PAGE_INTRO = (
    "The paper's PE chain on differential-drive robots simulated by MuJoCo (platforms built from the "
    "paper's physical parameters, Fukao's wheel coordinates), each driven by its formation controller "
    "at 100 Hz with a 20 N m torque limit, next to the ideal wheel model's run of the same sampled loop. "
    "The difference is what a physics engine adds: contacts, rolling, the bodies' full dynamics."
)


def write_physics_page(folder: Path, runs: Sequence[tuple[Result, Result]], *, links=()) -> Path:
    """The report's "physics check" page: for each ``(mujoco, ideal)`` pair, the summary table and
    the two comparison figures, in ``folder/<scenario>/``, and ``folder/index.html``."""
    from leaderfollower.robot.mujoco_loop import comparison  # noqa: PLC0415
    from leaderfollower.views.report import write_index  # noqa: PLC0415

    folder = Path(folder)
    figures, summaries = [], {}
    for mujoco, ideal in runs:
        name = mujoco.scenario_name
        (folder / name).mkdir(parents=True, exist_ok=True)
        for draw, filename in ((comparison_figure, COMPARISON), (deviation_figure, DEVIATION)):
            figures.append(draw(mujoco, ideal, folder / name / filename).in_folder(name))
        summary = mujoco.summary()
        summary["physics"]["ideal"] = comparison(mujoco, ideal)
        summaries[name] = summary
    return write_index(
        folder, figures, summaries, "Physics check: the paper's PE chain in MuJoCo", intro=PHYSICS_PAGE_INTRO,
        links=links,
    )  # fmt: skip

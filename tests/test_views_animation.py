"""Tests of leaderfollower.views.animation: frame times, frame counts read back, pixels of a frame."""

from __future__ import annotations

import imageio_ffmpeg
import numpy as np
import pytest
from PIL import Image
from test_plots import make_result

from leaderfollower import cli
from leaderfollower.engine.results import Result
from leaderfollower.views import animation
from leaderfollower.views.animation import Formation, FrameDrawer, frame_times, recorded_offsets, write_animation
from leaderfollower.views.style import REFERENCE_COLOR, robot_colors

OFFSETS = np.array([[0.0, 0.0], [2.0, 1.5], [-1.0, 3.0]])


def scene(samples: int = 41, duration: float = 4.0) -> Result:
    """Three robots at rest at known places for t <= 2, then R2 drives 4 m along +x; the reference
    at rest at the origin. Errors follow eq. (5) from the offsets, written out here."""
    t = np.linspace(0.0, duration, samples)
    n = 3
    x = np.tile([3.0, -3.0, 0.0], (samples, 1))
    y = np.tile([-3.0, -3.0, 3.5], (samples, 1))
    x[:, 1] += np.clip(t - 2.0, 0.0, None) * 2.0
    theta = np.tile([0.0, 0.0, np.pi / 2], (samples, 1))
    reference = np.zeros((samples, 5))
    leaders = np.array(["reference", "R1", "R1"])
    lx = np.stack([reference[:, 0], x[:, 0], x[:, 0]], axis=1)
    ly = np.stack([reference[:, 1], y[:, 0], y[:, 0]], axis=1)
    p_x, p_y = lx - x - OFFSETS[:, 0], ly - y - OFFSETS[:, 1]
    c, s = np.cos(theta), np.sin(theta)
    e = np.stack([-theta, c * p_x + s * p_y, -s * p_x + c * p_y], axis=-1)
    zeros = np.zeros((samples, n))
    return Result(
        scenario_name="tiny", controller="kinematic", t=t, names=np.array(["R1", "R2", "R3"]), leaders=leaders,
        x=x, y=y, theta=theta, v=zeros, omega=zeros, rho=np.ones((samples, n)), e=e,
        eta_tilde=np.zeros((samples, n, 2)), tau=np.zeros((samples, n, 2)),
        theta_hat=np.full((samples, n, 3), np.nan), reference=reference, params=np.ones((n, 3)),
    )  # fmt: skip


def rgb(color: str) -> np.ndarray:
    return np.array([int(color[k : k + 2], 16) for k in (1, 3, 5)])


def near(pixel: np.ndarray, color: str, tolerance: int = 12) -> bool:
    return bool(np.abs(pixel[:3].astype(int) - rgb(color)).max() <= tolerance)


# --------------------------------------------------------------------------------------------
# frame times


def test_a_100_s_run_at_speed_5_and_20_fps_has_401_frames():
    times = frame_times(0.0, 100.0, fps=20, speed=5)
    assert times.size == 401
    np.testing.assert_allclose(np.diff(times), 0.25, rtol=0, atol=1e-12)
    assert times[0] == 0.0 and times[-1] == pytest.approx(100.0, abs=1e-12)


def test_a_final_time_off_the_grid_still_gets_its_frame():
    times = frame_times(0.0, 10.1, fps=4, speed=1)  # step 0.25
    assert times.size == 42 and times[-2] == pytest.approx(10.0) and times[-1] == 10.1


# --------------------------------------------------------------------------------------------
# the drawing


def test_offsets_are_recovered_from_the_recorded_errors():
    np.testing.assert_allclose(recorded_offsets(scene()), OFFSETS, atol=1e-12)


def test_each_robot_is_drawn_in_its_colour_at_its_position_and_moves_with_it():
    result = scene()
    drawer = FrameDrawer(Formation.of(result), size=300, trail=1.0)
    colors = robot_colors(3)
    before = drawer.draw(1.0)
    assert before.shape == (300, 300, 4)
    for i in range(3):
        row, col = drawer.pixel(result.x[0, i], result.y[0, i])
        assert near(before[row, col], colors[i]), (i, before[row, col], colors[i])
    after = drawer.draw(4.0)  # R2 has moved 4 m along +x
    old_row, old_col = drawer.pixel(-3.0, -3.0)
    new_row, new_col = drawer.pixel(1.0, -3.0)
    assert near(after[new_row, new_col], colors[1])
    assert not near(after[old_row, old_col], colors[1], tolerance=60)  # only a thin trail may cross it
    for i in (0, 2):  # the others stay where they were
        row, col = drawer.pixel(result.x[0, i], result.y[0, i])
        assert near(after[row, col], colors[i])
    # the reference is a hollow black triangle: its outline is black, its inside is not filled
    ref_row, ref_col = drawer.pixel(0.0, 0.0)
    assert not near(after[ref_row, ref_col], REFERENCE_COLOR, tolerance=60)
    drawer.close()


def test_the_desired_place_is_a_hollow_circle_in_the_robots_colour():
    result = scene()
    drawer = FrameDrawer(Formation.of(result), size=400, trail=0.0)
    frame = drawer.draw(0.0)
    colors = robot_colors(3)
    place = np.array([result.x[0, 0], result.y[0, 0]]) - OFFSETS[2]  # R3's place: R1's position - d
    row, col = drawer.pixel(*place)
    assert not near(frame[row, col], colors[2])  # hollow: the centre is not painted
    ring = [frame[r, c] for r in range(row - 12, row + 13) for c in range(col - 12, col + 13)]
    assert any(near(p, colors[2], tolerance=40) for p in ring)  # but its outline is
    drawer.close()


# --------------------------------------------------------------------------------------------
# files


@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_the_file_has_the_stated_number_of_frames(tmp_path, suffix):
    result = make_result("dynamic", samples=81)  # 20 s
    path = tmp_path / f"formation{suffix}"
    count = write_animation(result, path, fps=5, speed=2, trail=3, size=128, progress=False)
    assert count == 51  # t = 0, 0.4, ..., 20
    if suffix == ".gif":
        with Image.open(path) as image:
            assert image.n_frames == 51
            assert image.size == (128, 128)
            assert image.info["duration"] == 200
    else:
        frames, _ = imageio_ffmpeg.count_frames_and_secs(str(path))
        assert frames == 51
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]


@pytest.mark.parametrize("controller", ["kinematic", "dynamic", "adaptive"])
def test_every_controller_and_broken_samples_animate(tmp_path, controller):
    result = make_result(controller, samples=41, holes=True, status="diverged")
    count = write_animation(result, tmp_path / "a.gif", fps=2, speed=4, size=96, progress=False)
    with Image.open(tmp_path / "a.gif") as image:
        assert image.n_frames == count == 11


def test_an_interrupted_animation_leaves_no_file(tmp_path, monkeypatch):
    calls = []
    draw = FrameDrawer.draw

    def interrupted(self, time):
        calls.append(time)
        if len(calls) > 3:
            raise KeyboardInterrupt
        return draw(self, time)

    monkeypatch.setattr(FrameDrawer, "draw", interrupted)
    for suffix in (".gif", ".mp4"):
        calls.clear()
        with pytest.raises(KeyboardInterrupt):
            write_animation(make_result(), tmp_path / f"a{suffix}", fps=5, speed=1, size=96, progress=False)
    assert list(tmp_path.iterdir()) == []


def test_the_run_animation_is_short(tmp_path):
    count = animation.write_run_animation(make_result(samples=401), tmp_path / "formation.gif")
    assert count == animation.RUN_ANIMATION_FRAMES
    with Image.open(tmp_path / "formation.gif") as image:
        assert image.n_frames == count and image.size[0] == animation.RUN_ANIMATION_SIZE


# --------------------------------------------------------------------------------------------
# the command


def test_animate_command_writes_the_frames_and_reports_them(tmp_path, capsys):
    results = make_result("adaptive", samples=41).save(tmp_path / "results.npz")
    code = cli.main(["animate", str(results), "--out", str(tmp_path / "movie.mp4"), "--fps", "4", "--speed", "2",
                     "--size", "96", "--no-progress"])  # fmt: skip
    assert code == 0
    assert imageio_ffmpeg.count_frames_and_secs(str(tmp_path / "movie.mp4"))[0] == 41
    assert "41 frames" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("options", "named"),
    [
        (["--out", "movie.avi"], "--out"),
        (["--out", "movie.gif", "--fps", "0"], "--fps"),
        (["--out", "movie.gif", "--speed", "-1"], "--speed"),
        (["--out", "movie.gif", "--trail", "nan"], "--trail"),
        (["--out", "movie.gif", "--size", "10"], "--size"),
    ],
)
def test_animate_bad_options_exit_2_with_one_line(tmp_path, capsys, monkeypatch, options, named):
    monkeypatch.chdir(tmp_path)
    make_result(samples=11).save(tmp_path / "results.npz")
    assert cli.main(["animate", "results.npz", *options]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and named in err and "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.npz"]


def test_animate_an_unreadable_results_file_exits_2(tmp_path, capsys):
    bad = tmp_path / "results.npz"
    bad.write_bytes(b"not an npz")
    assert cli.main(["animate", str(bad), "--out", str(tmp_path / "a.gif")]) == 2
    err = capsys.readouterr().err
    assert len(err.splitlines()) == 1 and "results.npz" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["results.npz"]


def test_run_writes_the_animation_and_the_page_and_no_animation_skips_it(tmp_path, capsys):
    from test_cli import scenario_text  # noqa: PLC0415

    scenario = tmp_path / "s.toml"
    scenario.write_text(scenario_text("paper-pe-dynamic", 2.0), encoding="utf-8")
    assert cli.main(["run", str(scenario), "--out", str(tmp_path / "a")]) == 0
    with Image.open(tmp_path / "a" / "formation.gif") as image:
        assert image.n_frames == animation.RUN_ANIMATION_FRAMES
    page = (tmp_path / "a" / "report.html").read_text(encoding="utf-8")
    assert '<script src="plotly.min.js"></script>' in page and (tmp_path / "a" / "plotly.min.js").is_file()
    assert "http://" not in page.split("<script type")[0] and "https://" not in page.split("<script type")[0]
    assert cli.main(["run", str(scenario), "--out", str(tmp_path / "b"), "--no-animation"]) == 0
    assert not (tmp_path / "b" / "formation.gif").exists() and (tmp_path / "b" / "report.html").is_file()
    assert not [p for p in (tmp_path / "a").iterdir() if "partial" in p.name]


def _fails(path):
    raise OSError(f"disk full writing {path}")


def test_work_in_the_background_returns_its_value_or_raises_its_error():
    from leaderfollower.views.parallel import Background  # noqa: PLC0415

    assert Background(sum, [1, 2, 3]).result() == 6
    with pytest.raises(OSError, match="disk full writing x"):
        Background(_fails, "x").result()

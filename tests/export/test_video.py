from __future__ import annotations

import dataclasses
import subprocess

import mujoco
import numpy as np
import pytest
from PIL import Image

from fast_warp.export.rollout import RolloutError
from fast_warp.export.video import ViewConfig, ffmpeg_executable, render_frames, render_video, viewer_model

from .conftest import make_rollout

W, H = 160, 120


@pytest.fixture(scope="module", autouse=True)
def gl_available():
    try:
        mujoco.Renderer(viewer_model(W, H), height=16, width=16).close()
    except Exception as e:  # noqa: BLE001
        pytest.skip(f"no offscreen GL backend (MUJOCO_GL=osmesa needs libosmesa6; egl needs a GPU): {e}")


@pytest.fixture(scope="module")
def short():
    return make_rollout(num_worlds=2, num_frames=6, fps=50.0)


def test_frames_not_blank_and_ghost_drawn(short):
    view = ViewConfig(shadows=False, reflection=False)
    with_ghost = list(render_frames(short, width=W, height=H, view=view, world=1))
    plain = list(render_frames(short, width=W, height=H, view=view, world=1, ghost=False))
    assert len(with_ghost) == short.num_frames and with_ghost[0].shape == (H, W, 3)
    assert (
        with_ghost[0].dtype == np.uint8 and with_ghost[0].std() > 10
    )  # sky, floor and robot, not one colour
    diff = np.abs(with_ghost[0].astype(int) - plain[0].astype(int)).sum(-1) > 30
    assert diff.mean() > 0.005  # the ghost covers part of the image
    ghost = with_ghost[0][diff].astype(int)
    # and is tinted green, a hue of no part of the grey/black/white G1
    assert ((ghost[:, 1] > ghost[:, 0] + 20) & (ghost[:, 1] > ghost[:, 2] + 20)).mean() > 0.5


def test_com_and_cop_markers_drawn(short):
    """Red CoM (sphere, plumb line, floor dot) and blue CoP dot: seen, not hidden inside the robot."""
    view = ViewConfig(shadows=False, reflection=False, distance=1.5, elevation=-30.0)
    bare = dataclasses.replace(short, com_w=None, cop_w=None, contact=None)
    kw = dict(width=W * 2, height=H * 2, view=view, ghost=False, duration=0.0)
    marked = next(render_frames(dataclasses.replace(short, contact=None), **kw)).astype(int)
    plain = next(render_frames(bare, **kw)).astype(int)
    px = marked[np.abs(marked - plain).sum(-1) > 30]
    r, g, b = px[:, 0], px[:, 1], px[:, 2]
    assert ((r > g + 80) & (r > b + 80)).sum() > 30, "CoM marker not visible"
    assert ((b > r + 80) & (b > g + 40)).sum() > 10, "CoP marker not visible"


def test_gif_size_frames_and_fps(short, tmp_path):
    path = render_video(short, tmp_path / "v.gif", width=W, height=H, fps=25.0)
    with Image.open(path) as im:
        assert im.size == (W, H) and im.n_frames == 3  # 6 frames at 50 fps -> t = 0, 0.04, 0.08 s
        assert im.info["duration"] == 40
        assert np.asarray(im.convert("RGB")).std() > 10
    assert sorted(p.name for p in tmp_path.iterdir()) == ["v.gif"]


def test_mp4(short, tmp_path):
    exe = ffmpeg_executable()
    if exe is None:
        pytest.skip("no ffmpeg executable (pip install imageio-ffmpeg)")
    path = render_video(short, tmp_path / "v.mp4", width=W, height=H)
    raw = subprocess.run([exe, "-v", "error", "-i", str(path), "-f", "rawvideo", "-pix_fmt", "rgb24", "-"],
                         capture_output=True, check=True).stdout  # fmt: skip
    frames = np.frombuffer(raw, np.uint8).reshape(-1, H, W, 3)
    assert len(frames) == short.num_frames and frames[0].std() > 10


def test_refusals(short, tmp_path):
    with pytest.raises(ValueError, match="must end in .gif or .mp4"):
        render_video(short, tmp_path / "v.avi")
    with pytest.raises(RolloutError, match="world 5 out of range"):
        render_video(short, tmp_path / "v.gif", world=5)
    bad = make_rollout(num_worlds=1, num_frames=3, reference=False)
    bad.qpos[0, 2, 0] = np.nan
    with pytest.raises(RolloutError, match="'qpos' is not finite"):
        render_video(bad, tmp_path / "v.gif")
    assert list(tmp_path.iterdir()) == []

from __future__ import annotations

import mujoco
import pytest
from PIL import Image
from pxr import Usd

from fast_warp.export.__main__ import main
from fast_warp.export.video import viewer_model

from .test_rollout import _motion_from


def test_usd_from_rollout_and_motion(rollout, tmp_path, capsys):
    rollout.save(tmp_path / "r.npz")
    assert (
        main(
            ["usd", str(tmp_path / "r.npz"), "--out", str(tmp_path / "r.usd"), "--capsules", "--worlds", "1"]
        )
        == 0
    )
    stage = Usd.Stage.Open(str(tmp_path / "r.usd"))
    assert stage.GetPrimAtPath("/World/env_1/ghost/pelvis") and not stage.GetPrimAtPath("/World/env_0")
    _motion_from(rollout).save(tmp_path / "m.npz")
    assert main(["usd", str(tmp_path / "m.npz"), "--out", str(tmp_path / "m.usda"), "--no-ghost"]) == 0
    stage = Usd.Stage.Open(str(tmp_path / "m.usda"))
    assert stage.GetEndTimeCode() == rollout.num_frames - 1 and not stage.GetPrimAtPath("/World/env_0/ghost")
    assert "1 world(s) × 12 frames at 50 fps" in capsys.readouterr().out


def test_video_from_motion(rollout, tmp_path):
    try:
        mujoco.Renderer(viewer_model(64, 48), height=16, width=16).close()
    except Exception as e:  # noqa: BLE001
        pytest.skip(f"no offscreen GL backend: {e}")
    _motion_from(rollout).save(tmp_path / "m.npz")
    out = tmp_path / "m.gif"
    args = [
        "video",
        str(tmp_path / "m.npz"),
        "--out",
        str(out),
        "--width",
        "64",
        "--height",
        "48",
        "--duration",
        "0.04",
    ]
    assert main(args) == 0
    with Image.open(out) as im:
        assert im.size == (64, 48) and im.n_frames == 3

"""Rollout -> video (GIF with Pillow, MP4 through an ffmpeg executable) with mujoco.Renderer.

The GL backend is fixed when mujoco is first imported: ``import fast_warp`` sets MUJOCO_GL
(egl with an NVIDIA driver, else osmesa where libOSMesa is found) if it is unset and mujoco is not
yet imported. The
reference is drawn as a translucent green ghost (its geoms added to the scene with alpha), the CoM
as a red sphere with a plumb line to a floor dot, the CoP as a blue floor dot joined to it, and foot
contacts as discs; the camera follows the pelvis with smoothing.
"""

from __future__ import annotations

import functools
import os
import shutil
import subprocess
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from fast_warp import robot
from fast_warp.assets import G1_XML
from fast_warp.export.formats import VIDEO_SUFFIXES
from fast_warp.export.rollout import Rollout, RolloutError

# The G1 is grey, black and white: a saturated translucent green, lit flat (emission), reads as the
# reference wherever it overlaps the robot. Markers are opaque and lit flat so shading never hides them.
GHOST_RGBA, GHOST_EMISSION = (0.1, 0.95, 0.35, 0.35), 0.6
COM_RGBA, COP_RGBA, CONTACT_RGBA = (0.95, 0.1, 0.1, 1.0), (0.15, 0.4, 1.0, 1.0), (1.0, 0.6, 0.1, 1.0)
BALANCE_RGBA = (1.0, 1.0, 1.0, 1.0)  # floor segment CoM projection -> CoP: the balance term's d
MARKER_EMISSION = 0.5


@dataclass
class ViewConfig:
    distance: float = 3.0  # m from the look-at point
    azimuth: float = 135.0  # deg
    elevation: float = -15.0  # deg
    height: float = 0.8  # look-at height blended with the pelvis height (m)
    follow_height: float = 0.3  # 0: fixed height, 1: follow the pelvis z fully
    smoothing: float = 0.25  # s, time constant of the look-at low-pass
    # Shadows and floor reflection make software (OSMesa) rendering ~4x slower: None = off there only.
    shadows: bool | None = None
    reflection: bool | None = None

    def effects(self) -> tuple[bool, bool]:
        auto = os.environ.get("MUJOCO_GL", "").lower() != "osmesa"
        return (
            auto if self.shadows is None else self.shadows,
            auto if self.reflection is None else self.reflection,
        )


GL_HINT = (
    "install OSMesa for CPU rendering (Debian/Ubuntu: apt-get install libosmesa6; Fedora: "
    "mesa-libOSMesa) or, with an NVIDIA driver, set MUJOCO_GL=egl"
)


def offscreen_gl_problem() -> str | None:
    """None when mujoco can render offscreen in this process, else why. A 16×16 frame takes
    milliseconds: CLIs check this before an evaluation whose video is written last."""
    import warnings

    model = mujoco.MjModel.from_xml_string(
        '<mujoco><visual><global offwidth="16" offheight="16"/></visual></mujoco>'
    )
    backend = os.environ.get("MUJOCO_GL") or "default (GLFW, needs a display)"
    renderer = None
    try:
        with warnings.catch_warnings():  # GLFW warns before it fails without a display
            warnings.simplefilter("ignore")
            renderer = mujoco.Renderer(model, height=16, width=16)
            renderer.update_scene(mujoco.MjData(model))
            renderer.render()
    except Exception as e:  # noqa: BLE001 - GL set-up errors come in many types
        first = str(e).splitlines()[0] if str(e) else type(e).__name__
        return f"no offscreen OpenGL context (MUJOCO_GL={backend}: {first[:120]}); {GL_HINT}"
    finally:
        if renderer is not None:
            renderer.close()
    return None


@functools.lru_cache(maxsize=4)
def viewer_model(width: int, height: int) -> mujoco.MjModel:
    """The G1 MJCF with a checker floor, a light and an offscreen buffer of at least width × height."""
    spec = mujoco.MjSpec.from_file(str(G1_XML))
    sky = spec.add_texture(name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX, width=256, height=256)
    sky.builtin, sky.rgb1, sky.rgb2 = (
        mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
        [0.55, 0.65, 0.8],
        [0.1, 0.12, 0.15],
    )
    tex = spec.add_texture(name="grid", type=mujoco.mjtTexture.mjTEXTURE_2D, width=512, height=512)
    tex.builtin = mujoco.mjtBuiltin.mjBUILTIN_CHECKER
    tex.rgb1, tex.rgb2 = [0.32, 0.36, 0.4], [0.26, 0.29, 0.33]
    mat = spec.add_material(name="grid", texrepeat=[1, 1], reflectance=0.1)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "grid"
    spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0, 0, 0.05], material="grid")
    spec.worldbody.add_light(pos=[0, 0, 4], dir=[0, 0, -1], type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL)
    model = spec.compile()
    model.vis.global_.offwidth = max(width, int(model.vis.global_.offwidth))
    model.vis.global_.offheight = max(height, int(model.vis.global_.offheight))
    return model


def _frame_indices(
    num_frames: int, src_fps: float, fps: float, start: float, duration: float | None
) -> np.ndarray:
    t_end = (
        (num_frames - 1) / src_fps if duration is None else min(start + duration, (num_frames - 1) / src_fps)
    )
    times = np.arange(start, t_end + 0.5 / src_fps, 1.0 / fps)
    idx = np.minimum(np.round(times * src_fps).astype(np.int64), num_frames - 1)
    if idx.size == 0:
        raise ValueError(f"no frames between {start} s and {t_end} s")
    return idx


def _add_geom(scene: mujoco.MjvScene, gtype: int, size, pos, rgba, to=None) -> None:
    """A marker geom at ``pos``; with ``to``, a connector (capsule) of width ``size[0]`` from pos to it."""
    if scene.ngeom >= scene.maxgeom:
        return
    g = scene.geoms[scene.ngeom]
    mujoco.mjv_initGeom(
        g,
        gtype,
        np.asarray(size, float),
        np.asarray(pos, float),
        np.eye(3).ravel(),
        np.asarray(rgba, np.float32),
    )
    if to is not None:
        mujoco.mjv_connector(g, gtype, float(size[0]), np.asarray(pos, float), np.asarray(to, float))
    g.emission = MARKER_EMISSION
    scene.ngeom += 1


def _add_balance_markers(scene: mujoco.MjvScene, com: np.ndarray | None, cop: np.ndarray | None) -> None:
    """CoM sphere with a plumb line to its floor projection, CoP on the floor, and the segment between.
    The CoM sits inside the pelvis, so the sphere alone is hidden most of the time: the plumb line and
    the floor dot show it from any camera; the CoP (z = 0) is drawn as a dot resting on the floor."""
    sphere, capsule = mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_CAPSULE
    r = 0.03
    if com is not None:
        ground = np.array([com[0], com[1], r])
        _add_geom(scene, sphere, [0.05, 0, 0], com, COM_RGBA)
        _add_geom(scene, capsule, [0.008, 0, 0], com, COM_RGBA, to=ground)
        _add_geom(scene, sphere, [r, 0, 0], ground, COM_RGBA)
    if cop is not None:
        _add_geom(scene, sphere, [r, 0, 0], [cop[0], cop[1], r], COP_RGBA)
    if com is not None and cop is not None:
        a, b = np.array([com[0], com[1], 0.01]), np.array([cop[0], cop[1], 0.01])
        if np.linalg.norm(b - a) > 1e-4:  # a zero-length connector has no direction
            _add_geom(scene, capsule, [0.006, 0, 0], a, BALANCE_RGBA, to=b)


def render_frames(
    rollout: Rollout,
    *,
    width: int = 640,
    height: int = 480,
    fps: float | None = None,
    ghost: bool = True,
    world: int = 0,
    start: float = 0.0,
    duration: float | None = None,
    view: ViewConfig | None = None,
) -> Iterator[np.ndarray]:
    """Yield (height, width, 3) uint8 frames of one world of the rollout."""
    rollout.validate()
    if not 0 <= world < rollout.num_worlds:
        raise RolloutError(f"rollout: world {world} out of range for {rollout.num_worlds} worlds")
    cam_cfg = view or ViewConfig()
    fps = float(fps or rollout.fps)
    idx = _frame_indices(rollout.num_frames, rollout.fps, fps, start, duration)
    model = viewer_model(width, height)
    data, ref = mujoco.MjData(model), mujoco.MjData(model)
    ghost = ghost and rollout.has_reference
    try:
        renderer = mujoco.Renderer(model, height=height, width=width)
    except Exception as e:  # noqa: BLE001 - GL set-up errors come in many types
        raise RuntimeError(f"no offscreen GL context ({type(e).__name__}: {e}); {GL_HINT}") from e
    opt, pert = mujoco.MjvOption(), mujoco.MjvPerturb()
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.distance, cam.azimuth, cam.elevation = cam_cfg.distance, cam_cfg.azimuth, cam_cfg.elevation
    alpha = 1.0 - np.exp(-1.0 / (fps * max(cam_cfg.smoothing, 1e-6)))
    feet = [robot.body_index(n) for n in robot.FEET_BODIES]
    shadows, reflection = cam_cfg.effects()
    lookat = None
    try:
        for t in idx:
            data.qpos[:] = rollout.qpos[world, t]
            mujoco.mj_kinematics(model, data)
            mujoco.mj_camlight(model, data)
            pelvis = rollout.body_pos_w[world, t, 0].astype(np.float64)
            target = pelvis.copy()
            target[2] = cam_cfg.height + cam_cfg.follow_height * (pelvis[2] - cam_cfg.height)
            lookat = target if lookat is None else lookat + alpha * (target - lookat)
            cam.lookat[:] = lookat
            renderer.update_scene(data, camera=cam, scene_option=opt)
            scene = renderer.scene
            scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = shadows
            scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = reflection
            if ghost:
                ref.qpos[:] = rollout.ref_qpos[world, t]
                mujoco.mj_kinematics(model, ref)
                n0 = scene.ngeom
                mujoco.mjv_addGeoms(model, ref, opt, pert, mujoco.mjtCatBit.mjCAT_DYNAMIC, scene)
                for g in range(n0, scene.ngeom):
                    scene.geoms[g].rgba[:] = GHOST_RGBA
                    scene.geoms[g].emission = GHOST_EMISSION
                    scene.geoms[g].texid = -1  # a textured mesh would keep its texture's colours
            com = None if rollout.com_w is None else rollout.com_w[world, t].astype(np.float64)
            cop = None if rollout.cop_w is None else rollout.cop_w[world, t].astype(np.float64)
            _add_balance_markers(scene, com, cop)
            cyl = mujoco.mjtGeom.mjGEOM_CYLINDER
            if rollout.contact is not None:
                for k, b in enumerate(feet):
                    if rollout.contact[world, t, k] > 0.5:
                        p = rollout.body_pos_w[world, t, b].copy()
                        p[2] = 0.002
                        _add_geom(scene, cyl, [0.07, 0.002, 0], p, CONTACT_RGBA)
            yield renderer.render().copy()
    finally:
        renderer.close()


def ffmpeg_executable() -> str | None:
    """ffmpeg from $IMAGEIO_FFMPEG_EXE, the imageio-ffmpeg package, or PATH (None if there is none)."""
    exe = os.environ.get("IMAGEIO_FFMPEG_EXE")
    if exe and Path(exe).is_file():
        return exe
    try:
        import imageio_ffmpeg

        return imageio_ffmpeg.get_ffmpeg_exe()
    except (ImportError, RuntimeError):
        return shutil.which("ffmpeg")


def _write_gif(frames: Iterator[np.ndarray], path: Path, fps: float) -> None:
    from PIL import Image

    images = (Image.fromarray(f).quantize(colors=256, method=Image.Quantize.MEDIANCUT) for f in frames)
    first = next(images)
    first.save(path, format="GIF", save_all=True, append_images=images, duration=1000.0 / fps, loop=0)


def _write_mp4(frames: Iterator[np.ndarray], path: Path, fps: float, width: int, height: int) -> None:
    exe = ffmpeg_executable()
    if exe is None:
        raise RuntimeError(
            "no MP4 encoder: pip install imageio-ffmpeg (or put ffmpeg on PATH), or write a .gif"
        )
    if width % 2 or height % 2:
        raise ValueError(f"MP4 (yuv420p) needs an even width and height, got {width}x{height}")
    cmd = [
        exe, "-y", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "rgb24", "-s", f"{width}x{height}",
        "-r", f"{fps:g}", "-i", "-", "-an", "-c:v", "libx264", "-pix_fmt", "yuv420p", "-crf", "20",
        "-movflags", "+faststart", "-f", "mp4", str(path),
    ]  # fmt: skip
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        for f in frames:
            proc.stdin.write(np.ascontiguousarray(f).tobytes())
    finally:
        proc.stdin.close()
        err = proc.stderr.read().decode(errors="replace")
        if proc.wait() != 0:
            raise RuntimeError(f"ffmpeg failed ({proc.returncode}): {err.strip()}")


def render_video(
    rollout: Rollout,
    path: str | os.PathLike,
    *,
    width: int = 640,
    height: int = 480,
    fps: float | None = None,
    ghost: bool = True,
    world: int = 0,
    start: float = 0.0,
    duration: float | None = None,
    view: ViewConfig | None = None,
) -> Path:
    """Render one world of the rollout to ``path`` (.gif or .mp4), written atomically; returns the path.

    fps defaults to the rollout's (frames are picked, not blended); start/duration in seconds.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in VIDEO_SUFFIXES:
        raise ValueError(f"{path}: video path must end in .gif or .mp4")
    fps = float(fps or rollout.fps)
    frames = render_frames(
        rollout, width=width, height=height, fps=fps, ghost=ghost, world=world, start=start,
        duration=duration, view=view,
    )  # fmt: skip
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp{suffix}")
    try:
        if suffix == ".gif":
            _write_gif(frames, tmp, fps)
        else:
            _write_mp4(frames, tmp, fps, width, height)
        os.replace(tmp, path)
    finally:
        frames.close()
        tmp.unlink(missing_ok=True)
    return path

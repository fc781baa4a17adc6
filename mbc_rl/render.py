"""Pictures of one robot: an MP4 from MuJoCo's offscreen renderer (headless), and the interactive viewer.

Rendering runs after the rollout on the CPU `env.mj_model`, from the recorded world's qpos, with the model's
tracking camera `track`. Headless GL: `choose_gl_backend()` (call it before mujoco is imported) picks OSMesa when
libOSMesa is installed, else EGL when libEGL is, else neither (MUJOCO_GL=disable: play still runs, without a video),
unless MUJOCO_GL is already set or a display exists. Shadows are off: with a
terrain hfield of ~1.4 M cells they cost 4x per frame in a software renderer (1.1 s vs 0.3 s at 320 x 240); and the
video's model holds only the ground around the recorded robot (`picture_model`).
"""

from __future__ import annotations

import ctypes.util
import os
import time

import numpy as np

NO_GL_HINT = ("install libosmesa6 (apt-get install -y libosmesa6) and set MUJOCO_GL=osmesa PYOPENGL_PLATFORM=osmesa, "
              "or use MUJOCO_GL=egl with a GPU driver")


def choose_gl_backend() -> str:
    """Set MUJOCO_GL / PYOPENGL_PLATFORM for a headless machine; returns the backend in use ('' = MuJoCo's default)."""
    if "MUJOCO_GL" not in os.environ and not has_display():
        backend = next((name for name, lib in (("osmesa", "OSMesa"), ("egl", "EGL")) if ctypes.util.find_library(lib)), None)
        if backend is None:  # MUJOCO_GL=egl without libEGL breaks `import mujoco` itself (PyOpenGL's EGL is None)
            os.environ["MUJOCO_GL"] = "disable"
        else:
            os.environ["MUJOCO_GL"] = backend
            os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    return os.environ.get("MUJOCO_GL", "")


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def picture_model(xml: str, terrain, qpos: np.ndarray, margin: float = 4.0):
    """The robot over only the ground its recorded base path [T, >=2] crosses, plus `margin` metres: the renderer
    draws every hfield cell each frame, and the full 0.02 m grid made a 10 s video take minutes on the CPU."""
    import mujoco

    spec = mujoco.MjSpec.from_file(xml)
    (x0, y0), (x1, y1) = qpos[:, :2].min(axis=0), qpos[:, :2].max(axis=0)
    terrain.add_to_spec(spec, window=(x0 - margin, x1 + margin, y0 - margin, y1 + margin))
    return spec.compile()


def render_frames(model, qpos: np.ndarray, perception: np.ndarray, stride: int, width: int = 320,
                  height: int = 240, camera: str = "track") -> list[np.ndarray]:
    """RGB frames of qpos[::stride]; a corner square shows perception (green on, red off).

    Raises RuntimeError with a hint when no OpenGL context can be made."""
    import mujoco

    try:
        renderer = mujoco.Renderer(model, height, width)
    except Exception as error:  # noqa: BLE001 - every GL backend fails with its own exception type
        raise RuntimeError(f"no OpenGL context (MUJOCO_GL={os.environ.get('MUJOCO_GL', '')!r}: {error}); "
                           f"{NO_GL_HINT}") from error
    data = mujoco.MjData(model)
    frames = []
    try:
        for t in range(0, qpos.shape[0], stride):
            data.qpos[:] = qpos[t]
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera=camera)
            renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
            frame = renderer.render().copy()
            frame[4:16, 4:16] = (40, 200, 40) if perception[t] else (220, 40, 40)
            frames.append(frame)
    finally:
        renderer.close()
    return frames


def write_mp4(path: str, frames: list[np.ndarray], fps: float) -> None:
    """H.264 through imageio's ffmpeg plugin; ImportError (with the pip line) when imageio is missing."""
    try:
        import imageio.v2 as imageio
    except ImportError as error:
        raise ImportError("imageio is not installed: pip install imageio imageio-ffmpeg") from error
    imageio.mimwrite(path, frames, fps=fps, codec="libx264", macro_block_size=8)


class LiveViewer:
    """MuJoCo's interactive viewer following one robot in real time (needs a display)."""

    def __init__(self, model, robot: int, dt: float) -> None:
        if not has_display():
            raise RuntimeError("--viewer needs a display (DISPLAY / WAYLAND_DISPLAY unset); use the MP4 under --out "
                               "instead, or run under a desktop session or Xvfb")
        import mujoco
        import mujoco.viewer

        self.mujoco, self.model, self.robot, self.dt = mujoco, model, robot, dt
        self.data = mujoco.MjData(model)
        try:
            self.viewer = mujoco.viewer.launch_passive(model, self.data)
        except Exception as error:  # noqa: BLE001 - GLFW reports a missing display or GL in several ways
            raise RuntimeError(f"cannot open MuJoCo's viewer: {error} (MUJOCO_GL must be glfw or unset)") from error
        self.last = time.time()

    def __call__(self, step: int, env) -> None:
        if not self.viewer.is_running():
            return
        self.data.qpos[:] = env.sim.qpos[self.robot].cpu().numpy()
        self.mujoco.mj_forward(self.model, self.data)
        self.viewer.sync()
        wait = self.dt - (time.time() - self.last)  # real time: one policy step per dt
        if wait > 0:
            time.sleep(wait)
        self.last = time.time()

    def close(self) -> None:
        self.viewer.close()

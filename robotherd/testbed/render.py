"""Off-screen video of a testbed experiment: MuJoCo's renderer through EGL (or OSMesa), overlays, H.264 MP4.

Frames are taken from the ``top`` camera's viewpoint (straight down on the arena centre) every ``speed / fps``
simulated seconds, so a video at ``fps`` frames per second plays ``speed`` times faster than simulated time; the
leader's glides are frames like any other, so it moves smoothly. Each frame is the arena, rendered at the frame's
height and the arena's aspect, and beside it a panel (Pillow) with the iteration, the action (``(epsilon)`` marks a
random one) and the target (red) and current (blue) fraction of robots per cell, as in the paper's figure 2.

GL: MuJoCo picks its OpenGL backend from ``MUJOCO_GL`` when it is first imported. :func:`choose_gl_backend` must run
before that: it keeps a backend the user set, else tries EGL and then OSMesa, each in a short child process (a
backend that fails to start cannot be swapped inside one process), and raises :class:`RenderError` with the
install hint when neither starts; a run without video takes none (:func:`without_gl`). Shadows, reflections, the
skybox and multisampling are switched off in the renderer's scene and context (software GL renders them slowly); the
model itself is left as it is.

The MP4 (libx264's ``ultrafast`` preset: encoding takes a fifth of the CPU of ``veryfast``, which the software
renderer needs, for files about three times larger, some 2 MB a minute at 720p) is written to a hidden temporary
file beside the destination and renamed over it only when complete.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from robotherd.files import commit, discard, temporary_beside

__all__ = ["CURRENT_RGB", "LEADER_COLORS", "MAX_COLUMNS", "PANEL_SHARE", "RenderError", "TARGET_RGB", "VideoRecorder", "arena_aspect",
           "choose_gl_backend", "draw_fraction_panel", "leader_rgb", "parse_size", "without_gl"]

_PROBE = "import mujoco; c = mujoco.GLContext(16, 16); c.make_current(); c.free()"
_INSTALL_HINT = ("install Mesa's EGL (apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri) or OSMesa "
                 "(apt-get install libosmesa6), or run with --no-video")
_FRAME_MARGIN = (0.1, 0.3)  # m added to the arena's width and height in the picture: the walls and a margin
TARGET_RGB = (214, 39, 40)
"""Colour of the target fraction bars (red, as in the paper's figure 2)."""
CURRENT_RGB = (31, 119, 180)
"""Colour of the current fraction bars (blue)."""
LEADER_COLORS = {"stay": (0.9, 0.12, 0.1, 0.85), "move": (0.2, 0.35, 0.95, 0.85)}
"""RGBA (0..1) of the projected leader while it executes Stay (red) and while it moves (blue)."""


def leader_rgb(mode: str) -> tuple[int, int, int]:
    """The leader's colour in ``mode`` (``"stay"`` or ``"move"``) as 8-bit RGB."""
    return tuple(int(round(255 * c)) for c in LEADER_COLORS[mode][:3])


PANEL_SHARE = 0.2
"""Least share of the frame's width left to the panel beside the arena picture."""
MAX_COLUMNS = 6
"""Most cells drawn as vertical bar pairs side by side; more cells (3x3, 4x4) get one row of horizontal bars
each, so the bars and their labels keep a readable size whatever the grid."""


def draw_fraction_panel(draw, box, target, counts, scale: float = 1.0) -> None:
    """The target (red) and current (blue) fraction of robots per cell, a pair of bars per cell (paper, fig. 2).

    ``draw`` is a Pillow ``ImageDraw``; ``box = (x0, top, x1, base)`` in pixels. Up to :data:`MAX_COLUMNS` cells:
    vertical bars, a fraction of 1 reaching ``top``, each cell's robot count above its blue bar and its index under
    the axis; more cells: one row per cell from ``top`` to ``base``, the index at the left, bars growing to the
    right (the longest bar, of the largest fraction, reaching about ``x1``, that fraction written under them) and
    the count after the blue bar. The legend is below ``base`` (about
    ``40 * scale`` pixels). ``scale`` sizes text and lines (1 for a 720-pixel-high frame).
    """
    x0, top, x1, base = box
    counts = np.asarray(counts)
    small = _font(max(8, int(16 * scale)))
    fractions = counts / max(1, counts.sum())
    if len(counts) > MAX_COLUMNS:
        row = (base - top) / (len(counts) + 1)
        label = _font(max(8, int(min(16 * scale, 0.8 * row))))
        left = x0 + int(28 * scale)
        # Many cells hold small fractions: the longest bar (target or current) spans the room, its fraction shown.
        full = max(float(np.max(target)), float(np.max(fractions)), 1e-9)
        reach = (x1 - left) * 0.8 / full  # room for the count after the longest bar
        draw.text((left, base - row * 0.8), f"longest bar {full:.2f}", fill="black", font=label)
        for v in range(len(counts)):
            y = top + v * row
            draw.text((x0, y + row * 0.15), str(v), fill="black", font=label)
            for k, (value, colour) in enumerate(((target[v], TARGET_RGB), (fractions[v], CURRENT_RGB))):
                by = y + row * (0.1 + 0.42 * k)
                draw.rectangle([left, by, left + reach * value, by + row * 0.38], fill=colour)
            draw.text((left + reach * fractions[v] + 4 * scale, y + row * 0.45), str(counts[v]), fill=CURRENT_RGB,
                      font=label)
        draw.line([left, top, left, base - row], fill="black", width=max(1, int(2 * scale)))
    else:
        tiny = _font(max(8, int(16 * scale)))
        slot = (x1 - x0) / len(counts)
        for v in range(len(counts)):
            x = x0 + v * slot
            for k, (value, colour) in enumerate(((target[v], TARGET_RGB), (fractions[v], CURRENT_RGB))):
                bx = x + slot * (0.1 + 0.4 * k)
                draw.rectangle([bx, base - (base - top) * value, bx + slot * 0.38, base], fill=colour)
            draw.text((x + slot * 0.5, base - (base - top) * fractions[v] - int(20 * scale)), str(counts[v]),
                      fill=CURRENT_RGB, font=tiny)
            draw.text((x + slot * 0.4, base + int(6 * scale)), str(v), fill="black", font=tiny)
        draw.line([x0, base, x1, base], fill="black", width=max(1, int(2 * scale)))
    legend = base + int(22 * scale)
    draw.text((x0, legend), "target", fill=TARGET_RGB, font=small)
    draw.text((x0 + (x1 - x0) // 2, legend), "current", fill=CURRENT_RGB, font=small)


class RenderError(RuntimeError):
    """No OpenGL backend could start, or the video could not be written."""


def choose_gl_backend() -> str:
    """Set ``MUJOCO_GL`` (unless the user did) to the first backend that starts: EGL, else OSMesa with a warning."""
    if "mujoco" in sys.modules and "MUJOCO_GL" not in os.environ:
        raise RenderError("choose_gl_backend() must run before mujoco is imported")
    chosen = os.environ.get("MUJOCO_GL")
    for backend in [chosen] if chosen else ["egl", "osmesa"]:
        env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)  # PyOpenGL must agree with MuJoCo
        probe = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True)
        if probe.returncode == 0:
            if backend != "egl" and not chosen:
                print("warning: EGL could not start; rendering with OSMesa (slower)", file=sys.stderr)
            os.environ["MUJOCO_GL"] = backend
            return backend
    tried = f"MUJOCO_GL={chosen}" if chosen else "EGL and OSMesa"
    raise RenderError(f"off-screen rendering could not start with {tried}; {_INSTALL_HINT}")


def without_gl() -> None:
    """For a process that renders nothing: ``MUJOCO_GL=disable`` (unless the user set a backend) before MuJoCo is
    imported, so that its import loads no OpenGL library (by default it loads GLFW: 0.05 s of CPU, twice that on
    a loaded machine). MuJoCo cannot render in such a process afterwards."""
    if "mujoco" not in sys.modules:
        os.environ.setdefault("MUJOCO_GL", "disable")


def arena_aspect(width: float = 3.2, height: float = 2.0) -> float:
    """Width / height of the picture of a ``width x height`` m arena with its walls and a margin."""
    return (width + _FRAME_MARGIN[0]) / (height + _FRAME_MARGIN[1])


def parse_size(text: str, aspect: float = arena_aspect()) -> tuple[int, int]:
    """``"1280x720"`` -> (1280, 720); both even, the height >= 90, and room for the panel beside an arena picture
    of ``aspect`` (:func:`arena_aspect`)."""
    try:
        width, height = (int(part) for part in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"size {text!r} is not WIDTHxHEIGHT, e.g. 1280x720") from None
    if height < 90 or width % 2 or height % 2:
        raise ValueError(f"size {text!r}: width and height must be even and the height at least 90 pixels")
    if width < aspect * height * 1.15:
        raise ValueError(f"size {text!r} leaves no room for the panel beside the arena; use a width of at least "
                         f"{int(np.ceil(aspect * height * 1.15))} for that height (e.g. 16:9)")
    return width, height


class VideoRecorder:
    """Collects frames of a running testbed and writes them as an H.264 MP4.

    Call it as the supervisor's ``on_period(testbed, status)``; call :meth:`close` to finish the file or
    :meth:`abort` to drop it.

    Args:
        testbed: the testbed being filmed (read only).
        path: the destination MP4.
        target: target fraction per cell.
        count: ``count(poses) -> counts``: robots per cell from poses (the supervisor's rule).
        size: (width, height) of the video, pixels.
        fps: frames per second of the video.
        speed: simulated seconds per video second.
        hold: seconds of video that repeat the last frame at the end.
    """

    def __init__(self, testbed, path: str | Path, target, count, size=(1280, 720), fps: int = 30,
                 speed: float = 4.0, hold: float = 1.0):
        import imageio.v2 as imageio
        import mujoco

        self.path = Path(path)
        self.target = np.asarray(target, dtype=float)
        self.count, self.fps, self.speed, self.hold = count, fps, speed, hold
        self.width, self.height = size
        grid = testbed.grid
        # The arena picture at the arena's aspect, narrowed (the camera then fits its width) where the panel would
        # get less than PANEL_SHARE of the frame.
        self.arena_width = min(2 * int(self.width * (1 - PANEL_SHARE) / 2),
                               2 * int(round(arena_aspect(grid.width, grid.height) * self.height / 2)))
        model = testbed.model
        samples, model.vis.quality.offsamples = model.vis.quality.offsamples, 0  # read once, by the GL context
        try:
            self._renderer = mujoco.Renderer(model, self.height, self.arena_width)
        finally:
            model.vis.quality.offsamples = samples
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION,
                     mujoco.mjtRndFlag.mjRND_SKYBOX):
            self._renderer.scene.flags[flag] = 0
        # The picture's height in metres: the arena's with its margin, or more where the frame cuts its width.
        seen = max(grid.height + _FRAME_MARGIN[1], (grid.width + _FRAME_MARGIN[0]) * self.height / self.arena_width)
        self._camera = self._top_view(mujoco, model, testbed.data, seen)
        self._temp = temporary_beside(self.path, ".mp4")  # ffmpeg writes it; close() renames it
        self._writer = imageio.get_writer(self._temp, format="FFMPEG", mode="I", fps=fps, codec="libx264",
                                          pixelformat="yuv420p", macro_block_size=2, ffmpeg_log_level="fatal",
                                          output_params=["-preset", "ultrafast", "-crf", "23"])
        self._next_time = None
        self._last = None
        self._arena = None  # (state key, image) of the last arena render
        self.frames = 0
        self.rendered = 0

    @staticmethod
    def _top_view(mujoco, model, data, picture_height: float):
        """A free camera straight down over the ``top`` camera's spot, at the distance that fits
        ``picture_height`` m (the arena's height, its walls and a margin) into the frame."""
        mujoco.mj_forward(model, data)
        top = model.camera("top").id
        camera = mujoco.MjvCamera()
        camera.type = mujoco.mjtCamera.mjCAMERA_FREE
        camera.lookat[:] = (data.cam_xpos[top][0], data.cam_xpos[top][1], 0.0)
        camera.elevation, camera.azimuth = -90.0, 90.0
        half_height = picture_height / 2
        camera.distance = half_height / np.tan(np.deg2rad(model.vis.global_.fovy) / 2)
        return camera

    def __call__(self, testbed, status) -> None:
        if self._next_time is None:
            self._next_time = testbed.time
        while testbed.time >= self._next_time - 1e-9:
            self._write(self._frame(testbed, status))
            self._next_time += self.speed / self.fps

    def _write(self, frame: np.ndarray) -> None:
        self._writer.append_data(frame)
        self._last = frame
        self.frames += 1

    def _frame(self, testbed, status) -> np.ndarray:
        from PIL import Image, ImageDraw

        data, model = testbed.data, testbed.model
        # Parked robots (still to 0.1 mm and 1 mrad) and a still leader of the same colour give the same picture.
        key = (np.round(data.qpos, 4).tobytes(), data.mocap_pos.tobytes(), model.geom_rgba.tobytes())
        if self._arena is None or self._arena[0] != key:
            self._renderer.update_scene(data, camera=self._camera)
            self._arena = (key, self._renderer.render())
            self.rendered += 1
        arena = self._arena[1]
        image = Image.new("RGB", (self.width, self.height), "white")
        image.paste(Image.fromarray(arena), (0, 0))
        draw = ImageDraw.Draw(image)
        self._panel(draw, self.count(testbed.poses()), status, testbed.time)
        return np.asarray(image)

    def _panel(self, draw, counts: np.ndarray, status, time: float) -> None:
        x0, w, h = self.arena_width, self.width - self.arena_width, self.height
        scale = h / 720
        font = _font(max(10, int(22 * scale)))
        small = _font(max(8, int(16 * scale)))
        pad = int(12 * scale)
        label = status.action + (" (epsilon)" if status.random else "")
        draw.text((x0 + pad, pad), f"k = {status.k}", fill="black", font=font)
        draw.text((x0 + pad, pad + int(30 * scale)), label or "start", fill="black", font=font)
        draw.text((x0 + pad, pad + int(64 * scale)), f"t = {time:6.1f} s", fill=(90, 90, 90), font=small)
        draw_fraction_panel(draw, (x0 + pad, int(130 * scale), x0 + w - pad, h - int(40 * scale)), self.target,
                            counts, scale)

    def close(self) -> Path:
        """Repeat the last frame for ``hold`` seconds, finish the MP4, check that it reads back whole and move it
        into place.

        Raises:
            OSError: ffmpeg did not finish the file (a full disk, say; ffmpeg's exit status is not reported by
                imageio, so the file is read back); the partial file is removed.
        """
        try:
            if self._last is not None:
                for _ in range(int(round(self.hold * self.fps))):
                    self._write(self._last)
            self._writer.close()
            self._check_written()
        except BaseException:
            self.abort()
            raise
        self._renderer.close()
        commit(self._temp, self.path)
        return self.path

    def _check_written(self) -> None:
        import imageio_ffmpeg

        try:
            frames = imageio_ffmpeg.count_frames_and_secs(str(self._temp))[0]
        except Exception as error:  # noqa: BLE001 - ffmpeg cannot read it: an unfinished file
            raise OSError(f"ffmpeg did not finish {str(self.path)!r}: the file does not read back "
                          f"({str(error).strip().splitlines()[-1] if str(error).strip() else type(error).__name__})"
                          ) from None
        if frames != self.frames:
            raise OSError(f"ffmpeg did not finish {str(self.path)!r}: {frames} of {self.frames} frames read back")

    def abort(self) -> None:
        """Drop the partial file."""
        try:
            self._writer.close()
        except Exception:  # the writer may already be broken; the file goes either way
            pass
        self._renderer.close()
        discard(self._temp)


def _font(size: int):
    from PIL import ImageFont

    return ImageFont.load_default(size=size)

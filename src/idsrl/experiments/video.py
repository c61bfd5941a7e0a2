"""Videos of a trained agent: greedy episodes rendered offscreen, written as a GIF or an MP4.

:func:`record_video` plays greedy episodes of an :class:`idsrl.Agent` (the policy, episode loop
and seeds of :meth:`idsrl.Agent.evaluate`) on a copy of the agent's task built with
``render_mode="rgb_array"``, and writes the frames of ``env.render()`` with imageio: ``.gif``
through its pillow plugin, ``.mp4`` through imageio-ffmpeg (``pip install 'idsrl[video]'``).
The file is encoded to a temporary file beside the target and renamed over it, so a failed or
interrupted encoding never leaves a half-written video (or destroys an older one).

MuJoCo renders offscreen through OpenGL; :func:`idsrl.experiments.gl.select_gl_backend` picks
the backend (EGL, else OSMesa) and records it in ``MUJOCO_GL`` (:mod:`idsrl.experiments.gl`
says when MuJoCo, Gymnasium and dm_control read it): :func:`record_video` selects it before it
builds a MuJoCo or dm_control env, or before the first ``render()`` of another env that renders
through MuJoCo.
"""

from __future__ import annotations

import contextlib
import importlib
import math
import os
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any, SupportsFloat

import gymnasium as gym
import numpy as np

from idsrl.core.io import current_umask, fsync_dir
from idsrl.envs import SparseReward, make_env, resolve_threshold
from idsrl.errors import ConfigError, EnvError
from idsrl.experiments.gl import select_gl_backend
from idsrl.training.evaluation import eval_start_seed, evaluate_policy

if TYPE_CHECKING:
    from idsrl.agent import Agent
    from idsrl.algo.config import Config

__all__ = [
    "MAX_GIF_FPS",
    "VIDEO_SUFFIXES",
    "check_video_path",
    "follow_tracked_body",
    "record_video",
]

VIDEO_SUFFIXES = (".gif", ".mp4")
"""The file types :func:`record_video` writes."""

MAX_GIF_FPS = 30
"""GIFs keep every k-th frame, the smallest k that plays at most this many frames a second."""

DEFAULT_FPS = 30
"""The frame rate of an env whose metadata has no ``render_fps``."""

VIDEO_EXTRA_HINT = "pip install 'idsrl[video]'"


def record_video(
    agent: Agent,
    path: Path,
    episodes: int = 1,
    seed: int | None = None,
    fps: int | None = None,
    width: int = 480,
    height: int = 480,
) -> dict[str, float]:
    """Render ``episodes`` greedy episodes of ``agent`` offscreen and write them to ``path``.

    The episodes are those of ``agent.evaluate(episodes, seed)``: the greedy policy, reset
    seeds ``seed, seed + 1, ...`` (default: the run's evaluation start states,
    :func:`idsrl.training.evaluation.eval_start_seed`), on the agent's task (sparsified as it was
    trained) built with ``render_mode="rgb_array"``. Each episode contributes the frame after
    ``reset`` and one after every step; frames are ``height x width`` RGB (a MuJoCo env
    renders at that size, other envs' frames are resized).

    ``fps`` is the rate the env's frames play at; the default, the env's
    ``metadata["render_fps"]`` (125 for MuJoCo's Hopper), is real time. An MP4 keeps every
    frame at ``fps``. A GIF keeps every k-th frame, for the smallest k with ``fps / k <=
    MAX_GIF_FPS`` (Hopper: every 5th, 25 fps), so it still plays at the same speed while
    staying small and playable: GIF delays are whole hundredths of a second, and browsers
    slow down delays under 2/100 s. The delay is rounded to a hundredth. A GIF loops forever.
    Pillow merges consecutive identical frames into one longer frame, so a GIF of a scene that
    stands still can hold fewer frames than ``frames`` (its timing is unchanged).

    Returns:
        ``return_mean``/``return_std`` of the env's (sparse, if sparsified) return, with
        ``dense_return_mean``/``dense_return_std`` too when the task is sparse,
        ``length_mean``, ``episodes``, ``frames`` (frames written) and ``fps`` (the file's
        playback rate).

    Raises:
        ConfigError: an extension other than .gif/.mp4, a bad count or size, imageio missing,
            or imageio-ffmpeg missing for an .mp4.
        EnvError: the env cannot be built or does not render RGB frames, or no OpenGL
            backend works (see :func:`select_gl_backend`).
    """
    path = Path(path)
    suffix = check_video_path(path)
    _check_args(suffix, episodes, fps, width, height)
    imageio = _import_imageio(suffix)
    if seed is None:
        seed = eval_start_seed(agent.config.seed)
    env = _render_env(agent.config, width, height)
    try:
        sparse = isinstance(env, SparseReward)
        rate, keep_every, delay_cs, play_fps = _frame_timing(env, fps, suffix)
        with (
            _atomic_target(path, suffix) as tmp,
            _open_writer(imageio, tmp, suffix, rate, 10 * delay_cs) as append,
        ):
            sink = _FrameSink(append, keep_every, width, height, agent.config.env)
            stats = evaluate_policy(agent.act, _Recorder(env, sink), episodes, seed)
    finally:
        env.close()
    return _video_result(stats, sparse, episodes, sink.written, play_fps)


def _render_env(config: Config, width: int, height: int) -> gym.Env[Any, Any]:
    """``config``'s task (sparsified as it was trained) built with ``render_mode="rgb_array"``
    (a Gymnasium MuJoCo env at ``width x height``), with the OpenGL backend selected when it
    renders through MuJoCo."""
    env_id = config.env
    tau = resolve_threshold(
        env_id,
        sparsity=config.sparsity,
        sparse_threshold=config.sparse_threshold,
        env_kwargs=config.env_kwargs,
    )
    kwargs = dict(config.env_kwargs)
    gymnasium_mujoco = _gymnasium_mujoco(env_id)
    if gymnasium_mujoco:
        kwargs.update(width=width, height=height)
    gl_selected = gymnasium_mujoco or env_id.split(":")[-1].startswith("dm_control/")
    if gl_selected:  # before the env is built: dm_control reads MUJOCO_GL at its import
        select_gl_backend()
    # The threshold is resolved above: the shipped table is keyed by the task's own kwargs.
    env = make_env(env_id, env_kwargs=kwargs, sparse_threshold=tau, render_mode="rgb_array")
    try:
        if not gl_selected and hasattr(env.unwrapped, "mujoco_renderer"):
            select_gl_backend()  # Gymnasium reads MUJOCO_GL at the first render()
    except BaseException:
        env.close()
        raise
    return env


def _frame_timing(
    env: gym.Env[Any, Any], fps: int | None, suffix: str
) -> tuple[float, int, int, float]:
    """The rate the env's frames play at, the GIF's k (every k-th frame kept; 1 for an MP4),
    the GIF's frame delay in hundredths of a second and the file's playback rate."""
    rate = float(fps if fps is not None else env.metadata.get("render_fps") or DEFAULT_FPS)
    keep_every = max(1, math.ceil(rate / MAX_GIF_FPS - 1e-9)) if suffix == ".gif" else 1
    delay_cs = max(2, round(100 * keep_every / rate))
    play_fps = 100 / delay_cs if suffix == ".gif" else rate
    return rate, keep_every, delay_cs, play_fps


def _video_result(
    stats: dict[str, float], sparse: bool, episodes: int, frames: int, play_fps: float
) -> dict[str, float]:
    """What :func:`record_video` returns, from the evaluation's ``stats``."""
    result = {
        "return_mean": stats["eval_return_mean"],
        "return_std": stats["eval_return_std"],
    }
    if sparse:
        result["dense_return_mean"] = stats["eval_dense_return_mean"]
        result["dense_return_std"] = stats["eval_dense_return_std"]
    result.update(
        length_mean=stats["eval_length_mean"],
        episodes=float(episodes),
        frames=float(frames),
        fps=float(play_fps),
    )
    return result


def check_video_path(path: Path) -> str:
    """The video type (``.gif`` or ``.mp4``) of ``path``; a :class:`ConfigError` for any other
    extension or a directory."""
    suffix = Path(path).suffix.lower()
    if suffix not in VIDEO_SUFFIXES:
        raise ConfigError(
            f"cannot write a video to {path}: the file name must end in "
            f"{' or '.join(VIDEO_SUFFIXES)}, not {suffix or 'nothing'!r}"
        )
    if Path(path).is_dir():
        raise ConfigError(f"cannot write a video to {path}: it is a directory")
    return suffix


def _check_args(suffix: str, episodes: int, fps: int | None, width: int, height: int) -> None:
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ConfigError(f"episodes must be an integer >= 1, got {episodes!r}")
    if fps is not None and (
        isinstance(fps, bool) or not isinstance(fps, int | float) or not fps > 0
    ):
        raise ConfigError(f"fps must be a positive number, got {fps!r}")
    for name, size in (("width", width), ("height", height)):
        if isinstance(size, bool) or not isinstance(size, int) or size < 1:
            raise ConfigError(f"{name} must be an integer >= 1, got {size!r}")
    if suffix == ".mp4" and (width % 2 or height % 2):
        raise ConfigError(
            f"an .mp4 (H.264, yuv420p) needs an even width and height, got {width}x{height}"
        )


def _import_imageio(suffix: str) -> Any:
    """The imageio package, checked to be able to write ``suffix``."""
    try:
        imageio = importlib.import_module("imageio")
        importlib.import_module("imageio.v2")
        importlib.import_module("imageio.v3")
    except ImportError as exc:
        raise ConfigError(f"writing videos needs imageio: {VIDEO_EXTRA_HINT}") from exc
    if suffix == ".mp4":
        try:
            ffmpeg = importlib.import_module("imageio_ffmpeg")
            ffmpeg.get_ffmpeg_exe()
        except (ImportError, RuntimeError) as exc:
            raise ConfigError(
                f"writing an .mp4 needs imageio-ffmpeg and its ffmpeg binary ({exc}): "
                f"{VIDEO_EXTRA_HINT}, or write a .gif instead"
            ) from exc
    return imageio


def _gymnasium_mujoco(env_id: str) -> bool:
    """Whether the registry says ``env_id`` is one of Gymnasium's MuJoCo envs (which take
    ``width`` and ``height``)."""
    spec = gym.registry.get(env_id.split(":")[-1])
    if spec is None:
        return False
    entry = spec.entry_point
    module = entry.split(":")[0] if isinstance(entry, str) else getattr(entry, "__module__", "")
    return str(module).startswith("gymnasium.envs.mujoco")


@contextlib.contextmanager
def _atomic_target(path: Path, suffix: str) -> Iterator[Path]:
    """A temporary path beside ``path`` to encode to; renamed over ``path`` on success and
    deleted on any error (or interrupt)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    # The temporary keeps the real suffix: the encoders pick the format by it.
    fd, name = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{suffix}", dir=path.parent)
    tmp = Path(name)
    try:
        # mkstemp creates the file 0600; give it the mode a plain open() would (0666 - umask).
        os.fchmod(fd, 0o666 & ~current_umask())
        os.close(fd)
        yield tmp
        with open(tmp, "rb") as handle:
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    fsync_dir(path.parent)


@contextlib.contextmanager
def _open_writer(
    imageio: Any, tmp: Path, suffix: str, fps: float, delay_ms: int
) -> Iterator[Callable[[np.ndarray], None]]:
    """``append(frame)`` for an encoder writing ``tmp``; the file is complete on exit."""
    if suffix == ".gif":
        with imageio.v3.imopen(tmp, "w", plugin="pillow", extension=".gif") as file:

            def append(frame: np.ndarray) -> None:
                file.write(frame, is_batch=False, duration=delay_ms, loop=0)

            yield append
    else:
        writer = imageio.v2.get_writer(
            tmp, format="FFMPEG", mode="I", fps=fps, codec="libx264", pixelformat="yuv420p",
            macro_block_size=2,
        )  # fmt: skip
        try:
            yield writer.append_data
        finally:
            writer.close()


class _FrameSink:
    """Checks each rendered frame and passes every ``keep_every``-th one to ``append``."""

    def __init__(
        self,
        append: Callable[[np.ndarray], None],
        keep_every: int,
        width: int,
        height: int,
        env_id: str,
    ) -> None:
        self._append = append
        self._keep_every = keep_every
        self._size = (width, height)
        self._env_id = env_id
        self.rendered = 0
        self.written = 0

    def __call__(self, rendered: Any) -> None:
        self._check(rendered)
        keep = self.rendered % self._keep_every == 0
        self.rendered += 1
        if keep:
            self._append(self._frame(rendered))
            self.written += 1

    def _check(self, rendered: Any) -> None:
        if not (
            isinstance(rendered, np.ndarray) and rendered.ndim == 3 and rendered.shape[-1] in (3, 4)
        ):
            got = type(rendered).__name__
            if isinstance(rendered, np.ndarray):
                got = f"an array of shape {rendered.shape}"
            raise EnvError(
                f"{self._env_id} does not render RGB frames with render_mode='rgb_array' "
                f"(render() returned {got})"
            )

    def _frame(self, rendered: np.ndarray) -> np.ndarray:
        frame = np.ascontiguousarray(rendered[..., :3], dtype=np.uint8)
        width, height = self._size
        if frame.shape[:2] != (height, width):
            from PIL import Image  # imageio's own dependency

            resized = Image.fromarray(frame).resize((width, height), Image.Resampling.BILINEAR)
            frame = np.asarray(resized)
        return frame


def follow_tracked_body(env: gym.Env[Any, Any]) -> bool:
    """Point the offscreen camera of a Gymnasium MuJoCo env at the body it should track.

    Gymnasium's locomotion envs name that body in their ``default_camera_config``
    (``trackbodyid``: the torso of Hopper, Walker2d, HalfCheetah, Ant ...) but render
    ``rgb_array`` frames through a free camera (Gymnasium 1.x sets ``mjCAMERA_FREE`` on every
    render), and a free camera ignores ``trackbodyid``: its look-at point stays where the
    config put it, so an agent that moves forward leaves the picture within a few seconds.
    This moves the look-at point's x and y to the body's subtree centre of mass (what MuJoCo's
    tracking camera follows); its height stays the configured one, so the picture does not
    bounce with the body. Call it before each ``render()``; it acts once the viewer exists
    (after the first render) and returns whether it moved the camera. Envs without such a
    body (or rendering through a named camera) are left alone.
    """
    base = env.unwrapped
    renderer = getattr(base, "mujoco_renderer", None)
    config = getattr(renderer, "default_cam_config", None) or {}
    body = config.get("trackbodyid")
    viewer = getattr(renderer, "viewer", None)
    if body is None or int(body) < 0 or viewer is None:
        return False
    if getattr(renderer, "camera_id", -1) not in (-1, None):
        return False
    com = np.asarray(base.data.subtree_com[int(body)])  # type: ignore[attr-defined]
    viewer.cam.lookat[0] = float(com[0])
    viewer.cam.lookat[1] = float(com[1])
    return True


class _Recorder(gym.Wrapper[Any, Any, Any, Any]):
    """Sends ``env.render()`` to ``sink`` after every reset and step."""

    def __init__(self, env: gym.Env[Any, Any], sink: Callable[[Any], None]) -> None:
        super().__init__(env)
        self._sink = sink

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        out = self.env.reset(seed=seed, options=options)
        self._record()
        return out

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        out = self.env.step(action)
        self._record()
        return out

    def _record(self) -> None:
        follow_tracked_body(self.env)
        try:
            rendered = self.env.render()
        except gym.error.DependencyNotInstalled as exc:
            raise EnvError(
                f"rendering {self.spec.id if self.spec else 'this env'} needs a dependency "
                f"that is not installed: {exc}"
            ) from exc
        self._sink(rendered)

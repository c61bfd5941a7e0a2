"""Videos of a trained agent (idsrl.experiments.video): GIF/MP4 writing, and the OpenGL backend
choice (idsrl.experiments.gl)."""

from __future__ import annotations

import dataclasses
import math
import os
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from idsrl import Agent, Config, train
from idsrl.errors import ConfigError, EnvError
from idsrl.experiments import gl as opengl
from idsrl.experiments import video
from idsrl.experiments.gl import select_gl_backend
from idsrl.experiments.video import record_video

iio = pytest.importorskip("imageio.v3", reason="imageio is not installed (idsrl[video])")

# A tiny SAC agent on Hopper (a MuJoCo env, rendered at 125 fps: GIFs keep every 5th frame).
HOPPER_FPS, KEEP_EVERY = 125, 5
WIDTH, HEIGHT = 96, 64  # not square, to catch a swapped width and height


@pytest.fixture(scope="module")
def agent() -> Agent:
    config = Config(
        algo="sac", env="Hopper-v5", env_kwargs={"max_episode_steps": 30}, steps=40,
        learning_starts=30, eval_every=40, eval_episodes=1, hidden_sizes=(8, 8), batch_size=16,
        buffer_size=500, progress=False, tensorboard=False, seed=0, device="cpu", threads=1,
    )  # fmt: skip
    return train(config).agent


@pytest.fixture(scope="module")
def gl() -> Iterator[str]:
    """A working offscreen backend (MUJOCO_GL as it was is restored afterwards), or skip."""
    before = os.environ.get("MUJOCO_GL")
    try:
        backend = select_gl_backend()
    except (EnvError, ConfigError) as exc:
        pytest.skip(f"no OpenGL backend for MuJoCo rendering: {exc}")
    if before is not None and backend in opengl.GL_BACKENDS:  # preset: check it renders
        reason = opengl._probe(backend)
        if reason is not None:
            pytest.skip(f"MUJOCO_GL={backend} does not work here: {reason}")
    yield backend
    if before is None:
        os.environ.pop("MUJOCO_GL", None)
    else:
        os.environ["MUJOCO_GL"] = before


def with_config(agent: Agent, **changes: object) -> Agent:
    """The same networks acting on a task changed by ``changes``."""
    copy = Agent(agent.learner, agent.action_space)
    copy.config = dataclasses.replace(agent.config, **changes)  # type: ignore[arg-type]
    return copy


def test_gif_is_written_readable_and_matches_evaluate(gl, agent, tmp_path: Path) -> None:
    path = tmp_path / "hopper.gif"
    result = record_video(agent, path, episodes=2, seed=7, width=WIDTH, height=HEIGHT)
    evaluation = agent.evaluate(episodes=2, seed=7)  # same policy, seeds and episodes
    assert result["return_mean"] == pytest.approx(evaluation["eval_return_mean"])
    assert result["return_std"] == pytest.approx(evaluation["eval_return_std"])
    assert result["length_mean"] == evaluation["eval_length_mean"]
    assert "dense_return_mean" not in result  # a dense task
    # One frame after each reset and one after each step, then every 5th of them.
    rendered = 2 * (result["length_mean"] + 1)
    assert result["frames"] == math.ceil(rendered / KEEP_EVERY)
    assert result["fps"] == HOPPER_FPS / KEEP_EVERY == 25

    frames = iio.imread(path, index=None)
    assert frames.shape == (result["frames"], HEIGHT, WIDTH, 3)
    assert any(not np.array_equal(frames[0], frame) for frame in frames[1:])
    meta = iio.immeta(path)
    assert meta["loop"] == 0  # loops forever
    assert meta["duration"] == 1000 / 25  # real time: 5 frames of 8 ms each
    assert sorted(p.name for p in tmp_path.iterdir()) == ["hopper.gif"]  # no temporary left


def test_sparse_task_reports_both_returns(gl, agent, tmp_path: Path) -> None:
    # The shipped threshold is found although the render env is built with width and height.
    sparse = with_config(agent, env_kwargs={}, sparsity=0.9)
    result = record_video(sparse, tmp_path / "sparse.gif", width=32, height=32)
    evaluation = sparse.evaluate(episodes=1)
    assert result["return_mean"] == pytest.approx(evaluation["eval_return_mean"])
    assert result["dense_return_mean"] == pytest.approx(evaluation["eval_dense_return_mean"])
    assert result["dense_return_std"] == 0.0
    assert result["return_mean"] != result["dense_return_mean"]


def test_explicit_fps_sets_the_subsampling(gl, agent, tmp_path: Path) -> None:
    path = tmp_path / "slow.gif"
    result = record_video(agent, path, fps=20, width=32, height=32)
    assert result["fps"] == 20  # at most 30 fps already: every frame is kept
    assert result["frames"] == result["length_mean"] + 1
    assert iio.immeta(path)["duration"] == 50


def test_mp4(gl, agent, tmp_path: Path) -> None:
    pytest.importorskip("imageio_ffmpeg", reason="imageio-ffmpeg is not installed")
    import imageio.v2

    path = tmp_path / "hopper.mp4"
    result = record_video(agent, path, width=WIDTH, height=HEIGHT)
    assert result["fps"] == HOPPER_FPS
    assert result["frames"] == result["length_mean"] + 1  # an mp4 keeps every frame
    frames = imageio.v2.mimread(path, format="FFMPEG")
    assert len(frames) == result["frames"]
    assert frames[0].shape == (HEIGHT, WIDTH, 3)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["hopper.mp4"]


@pytest.mark.parametrize("name", ["run.avi", "run", "run.gif.txt"])
def test_other_extensions_are_refused(agent, tmp_path: Path, name: str) -> None:
    with pytest.raises(ConfigError, match=r"must end in \.gif or \.mp4"):
        record_video(agent, tmp_path / name)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"episodes": 0}, "episodes must be"),
        ({"width": 0}, "width must be"),
        ({"fps": -1}, "fps must be"),
        ({"width": 95, "suffix": ".mp4"}, "even width and height"),
    ],
)
def test_bad_arguments_are_refused(agent, tmp_path: Path, changes, message: str) -> None:
    suffix = changes.pop("suffix", ".gif")
    with pytest.raises(ConfigError, match=message):
        record_video(agent, tmp_path / f"run{suffix}", **changes)


def test_missing_imageio_is_a_clear_error(agent, tmp_path, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "imageio", None)
    needs = r"writing videos needs imageio: pip install 'idsrl\[video\]'"
    with pytest.raises(ConfigError, match=needs):
        record_video(agent, tmp_path / "run.gif")
    assert list(tmp_path.iterdir()) == []


def test_mp4_without_imageio_ffmpeg_is_a_clear_error(agent, tmp_path, monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)
    with pytest.raises(ConfigError, match=r"imageio-ffmpeg.*pip install 'idsrl\[video\]'.*\.gif"):
        record_video(agent, tmp_path / "run.mp4")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("existing", [False, True])
def test_failed_encoding_leaves_no_partial_file(
    gl, agent, tmp_path, monkeypatch, existing: bool
) -> None:
    from imageio.plugins.pillow import PillowPlugin

    path = tmp_path / "run.gif"
    if existing:
        path.write_bytes(b"the previous video")
    write = PillowPlugin.write
    calls = []

    def failing_write(self, *args, **kwargs):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("encoder failed")
        return write(self, *args, **kwargs)

    monkeypatch.setattr(PillowPlugin, "write", failing_write)
    with pytest.raises(RuntimeError, match="encoder failed"):
        record_video(agent, path, width=32, height=32)
    assert len(calls) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == (["run.gif"] if existing else [])
    if existing:
        assert path.read_bytes() == b"the previous video"


def test_frames_are_checked_and_resized() -> None:
    kept: list[np.ndarray] = []
    sink = video._FrameSink(kept.append, keep_every=2, width=8, height=6, env_id="Toy-v0")
    for value in range(5):
        sink(np.full((30, 40, 4), value, dtype=np.uint8))  # RGBA, another size
    assert sink.rendered == 5 and sink.written == 3
    assert [frame.shape for frame in kept] == [(6, 8, 3)] * 3
    assert [int(frame[0, 0, 0]) for frame in kept] == [0, 2, 4]
    with pytest.raises(EnvError, match=r"does not render RGB frames .*returned NoneType"):
        sink(None)  # checked although it would not be kept
    with pytest.raises(EnvError, match=r"an array of shape \(4, 4\)"):
        sink(np.zeros((4, 4)))


@pytest.fixture
def unset_gl(monkeypatch) -> pytest.MonkeyPatch:
    """MUJOCO_GL unset, restored afterwards even when the code under test sets it."""
    monkeypatch.setenv("MUJOCO_GL", "egl")  # records the original value for teardown
    monkeypatch.delenv("MUJOCO_GL")
    return monkeypatch


@pytest.fixture
def no_gl_env(unset_gl) -> pytest.MonkeyPatch:
    """``unset_gl``, and a process whose PyOpenGL has not chosen a platform yet."""
    unset_gl.setattr(opengl, "_pyopengl_platform", lambda: None)
    return unset_gl


def test_a_set_mujoco_gl_is_respected(no_gl_env) -> None:
    no_gl_env.setattr(opengl, "_probe", lambda backend: pytest.fail("probed"))
    no_gl_env.setenv("MUJOCO_GL", "osmesa")
    assert select_gl_backend() == "osmesa"
    no_gl_env.setenv("MUJOCO_GL", "EGL")  # mujoco accepts it, Gymnasium's renderer does not
    with pytest.raises(ConfigError, match="MUJOCO_GL='EGL' is not a backend"):
        select_gl_backend()


def test_backends_are_probed_in_order(no_gl_env) -> None:
    probed = []

    def probe(backend: str) -> str | None:
        probed.append(backend)
        return "libEGL.so.1: cannot open shared object file" if backend == "egl" else None

    no_gl_env.setattr(opengl, "_probe", probe)
    assert select_gl_backend() == "osmesa"
    assert probed == ["egl", "osmesa"]
    assert os.environ["MUJOCO_GL"] == "osmesa"
    assert select_gl_backend() == "osmesa" and probed == ["egl", "osmesa"]  # no second probe


def test_no_working_backend_is_one_clear_line(no_gl_env) -> None:
    no_gl_env.setattr(opengl, "_probe", lambda backend: f"no {backend} here")
    with pytest.raises(EnvError) as caught:
        select_gl_backend()
    message = str(caught.value)
    assert "\n" not in message
    assert "MUJOCO_GL=egl: no egl here" in message and "MUJOCO_GL=osmesa: no osmesa here" in message
    assert "install the EGL" in message and "OSMesa" in message and "set MUJOCO_GL" in message
    assert "MUJOCO_GL" not in os.environ


def test_pyopengl_platform_of_the_process_limits_the_choice(no_gl_env) -> None:
    no_gl_env.setattr(opengl, "_pyopengl_platform", lambda: "egl")
    probed = []
    no_gl_env.setattr(opengl, "_probe", lambda backend: probed.append(backend) or "fails")
    with pytest.raises(EnvError, match="osmesa: PyOpenGL in this process is set up for the egl"):
        select_gl_backend()
    assert probed == ["egl"]  # osmesa could not load in this process: not probed
    no_gl_env.setenv("MUJOCO_GL", "osmesa")
    with pytest.raises(EnvError, match="MUJOCO_GL=osmesa cannot load in this process"):
        select_gl_backend()


def test_pyopengl_4s_linux_platform_serves_egl_not_osmesa(no_gl_env) -> None:
    # PyOpenGL >= 4 names one platform "linux" for EGL and GLX contexts: after an EGL render
    # in this process EGL is still chosen (and probed), OSMesa is not.
    no_gl_env.setattr(opengl, "_pyopengl_platform", lambda: "linux")
    probed = []
    no_gl_env.setattr(opengl, "_probe", lambda backend: probed.append(backend) or None)
    assert select_gl_backend() == "egl" and probed == ["egl"]
    assert select_gl_backend() == "egl"  # set now: respected without a probe
    no_gl_env.setenv("MUJOCO_GL", "osmesa")
    with pytest.raises(EnvError, match=r"linux platform.*fresh process with MUJOCO_GL=egl,"):
        select_gl_backend()
    no_gl_env.delenv("MUJOCO_GL")
    no_gl_env.setattr(opengl, "_probe", lambda backend: probed.append(backend) or "no EGL here")
    with pytest.raises(EnvError, match="MUJOCO_GL=osmesa: PyOpenGL in this process is set up"):
        select_gl_backend()
    assert probed == ["egl", "egl"]


def test_real_probe_finds_a_backend(unset_gl) -> None:
    try:
        backend = select_gl_backend()
    except EnvError as exc:
        pytest.skip(f"no OpenGL backend for MuJoCo rendering: {exc}")
    assert backend in opengl.GL_BACKENDS and os.environ["MUJOCO_GL"] == backend


def test_the_camera_follows_the_tracked_body(gl) -> None:
    """Gymnasium's Hopper names its torso as the body to track but renders through a free
    camera that ignores it; the recorder moves the look-at point with the torso, so a hopper
    5 m down the track is still in the picture."""
    import gymnasium as gym
    import mujoco

    from idsrl.experiments.video import follow_tracked_body

    env = gym.make("Hopper-v5", render_mode="rgb_array", width=64, height=64)
    try:
        env.reset(seed=0)
        assert not follow_tracked_body(env)  # no viewer before the first render
        still = env.render()
        base = env.unwrapped
        base.data.qpos[0] += 5.0  # the root slides 5 m forward
        mujoco.mj_forward(base.model, base.data)
        away = env.render()  # the free camera as Gymnasium leaves it: the hopper is gone
        assert follow_tracked_body(env)
        cam = base.mujoco_renderer.viewer.cam
        body = base.mujoco_renderer.default_cam_config["trackbodyid"]
        assert cam.lookat[0] == pytest.approx(base.data.subtree_com[body][0])
        assert cam.lookat[2] == pytest.approx(1.15)  # the configured height is kept
        followed = env.render()

        # The hopper's pixels (orange-brown: red over green over blue) are in the followed
        # frame as at the start, and gone from the unfollowed one.
        def hopper_pixels(frame: np.ndarray) -> int:
            r, g, b = (frame[..., k].astype(int) for k in range(3))
            return int(((r > g + 25) & (g > b + 10)).sum())

        assert hopper_pixels(still) > 20 and hopper_pixels(away) == 0
        assert hopper_pixels(followed) > hopper_pixels(still) // 2
    finally:
        env.close()


def test_a_classic_control_task_renders_without_opengl(tmp_path: Path) -> None:
    """MountainCar draws with pygame (the video extra), not MuJoCo: frames resized to the
    asked size, and the episode is evaluate's."""
    pytest.importorskip("pygame", reason="pygame is not installed (idsrl[video])")
    config = Config(
        algo="sac", env="MountainCarContinuous-v0", env_kwargs={"max_episode_steps": 12},
        steps=30, learning_starts=20, eval_every=30, eval_episodes=1, hidden_sizes=(8, 8),
        batch_size=8, buffer_size=100, progress=False, tensorboard=False, seed=0,
        device="cpu", threads=1,
    )  # fmt: skip
    car = train(config).agent
    path = tmp_path / "car.gif"
    result = record_video(car, path, seed=3, width=WIDTH, height=HEIGHT)
    assert result["return_mean"] == pytest.approx(
        car.evaluate(episodes=1, seed=3)["eval_return_mean"]
    )
    assert result["length_mean"] == 12
    frames = iio.imread(path, index=None)
    assert frames.shape[1:] == (HEIGHT, WIDTH, 3)
    assert 1 < frames.shape[0] <= result["frames"] == 13  # 30 fps: every frame kept

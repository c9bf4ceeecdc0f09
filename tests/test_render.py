"""Rendering (issue 14): frame layout and content, real-time frame rate, vector-env rendering, dolc-demo videos."""

import math
import time
import warnings

import gymnasium as gym
import numpy as np
import pytest

import dolc_gym
from bench.demo import main as demo_main
from dolc_gym import render as R
from dolc_gym.envs.two_link_dob import TwoLinkDOBEnv
from dolc_gym.envs.two_link_dob_vector import TwoLinkDOBVectorEnv
from dolc_gym.physics import ArmParams, inverse_kinematics
from dolc_gym.task import CircleTask

P = ArmParams()
TASK = CircleTask()
PATH = TASK.cartesian(np.linspace(0.0, TASK.period_s, 2001))[0]


def _joints(tip):
    q = inverse_kinematics(P, np.asarray(tip), elbow=-1)
    elbow = P.l1 * np.array([math.cos(q[0]), math.sin(q[0])])
    return np.array([[0.0, 0.0], elbow, tip])


def _renderer(size=R.DEFAULT_SIZE):
    q_d = inverse_kinematics(P, PATH, elbow=-1)
    return R.ArmRenderer(PATH, size=size, fit_xy=R.reference_arm_points(P.l1, q_d, PATH), period_s=TASK.period_s)


def _mid_trial_frame(size=R.DEFAULT_SIZE, steps=700):
    env = TwoLinkDOBEnv(render_mode="rgb_array", render_size=size)
    env.reset(seed=0)
    for _ in range(steps):
        env.step(np.zeros(2))
    return env, env.render()


def _near(img, color, tol=40.0):
    return np.linalg.norm(img.astype(float) - np.array(color, dtype=float), axis=-1) < tol


@pytest.mark.parametrize("size", [(768, 432), (640, 480), (480, 240), (160, 90)])
def test_frame_shape_dtype(size):
    """draw_frame and the env return (H, W, 3) uint8 frames of the requested size."""
    tip = PATH[300]
    frame = R.draw_frame(_joints(tip), PATH, PATH[:301], tip, size=size, trial=1, time_s=0.3, scenario="nominal")
    assert frame.shape == (size[1], size[0], 3) and frame.dtype == np.uint8
    _, f = _mid_trial_frame(size, steps=5)
    assert f.shape == (size[1], size[0], 3) and f.dtype == np.uint8


@pytest.mark.parametrize("size", [(768, 432), (640, 480)])
def test_whole_frame_is_used(size):
    """Every quarter of the frame holds drawn content (not only background and grid)."""
    _, f = _mid_trial_frame(size)
    content = f.min(axis=-1) < 190  # background, bar, grid and axis colours are all lighter
    H, W = content.shape
    for rows in (slice(0, H // 2), slice(H // 2, H)):
        for cols in (slice(0, W // 2), slice(W // 2, W)):
            assert content[rows, cols].mean() > 0.004, (rows, cols, content[rows, cols].mean())


@pytest.mark.parametrize("size", [(768, 432), (640, 480)])
@pytest.mark.parametrize("direction", [(1.0, 0.0), (0.0, 1.0), (-0.6, -0.8)])
def test_inset_shows_a_2mm_error(size, direction):
    """In the inset, the desired (green) and actual (red) tip markers are 2 mm apart at the inset's
    scale (+-5 mm), in the error's direction."""
    ren = _renderer(size)
    xd = PATH[500]
    u = np.array(direction)
    tip = xd + 2e-3 * u
    frame = ren.frame(_joints(tip), PATH[:501], xd, trial=3, time_s=0.5, scenario="nominal")
    x0, y0, x1, y1 = ren.layout.inset_box
    inset = frame[y0:y1, x0:x1]
    assert ren.inset_half_width_mm(2.0) == 5.0
    green = np.argwhere(_near(inset, R.COLORS["desired"]))
    red = np.argwhere(_near(inset, R.COLORS["actual"]))
    assert len(green) > 20 and len(red) > 20
    (gr, gc), (rr, rc) = green.mean(axis=0), red.mean(axis=0)
    expected = 2.0 * ren.layout.inset_px_per_mm(5.0)
    assert expected > 15  # mm-level errors are visible: > 7 px per mm
    d = np.array([rc - gc, -(rr - gr)])  # (right, up) in pixels
    assert np.linalg.norm(d) == pytest.approx(expected, rel=0.15)
    assert d @ u / np.linalg.norm(d) > 0.97
    # the desired marker sits at the inset centre
    assert abs(gc - (x1 - x0) / 2) < 3 and abs(gr - (y1 - y0) / 2) < 3
    # in the main view the same error is about one pixel: the inset is what makes it visible
    assert 2e-3 * ren.layout.scale_px_per_m < 1.5


def test_text_is_drawn_and_follows_the_values():
    """The text bar holds text, and it changes with the trial number and the error (nothing else does)."""
    ren = _renderer()
    xd = PATH[500]
    j = _joints(xd + np.array([1e-3, 0.0]))
    a = ren.frame(j, PATH[:501], xd, trial=1, time_s=0.5, scenario="nominal")
    b = ren.frame(j, PATH[:501], xd, trial=20, time_s=0.5, scenario="nominal")
    x0, y0, x1, y1 = ren.layout.text_box
    bar_a = a[y0:y1, x0:x1]
    assert (bar_a.min(axis=-1) < 120).sum() > 200  # dark text pixels
    diff = np.any(a != b, axis=-1)
    assert diff[y0:y1].any() and not diff[y1:].any()
    blank = ren.frame(j, PATH[:501], xd)  # no trial/time/scenario: less text
    assert (blank[y0:y1].min(axis=-1) < 120).sum() < (bar_a.min(axis=-1) < 120).sum()


def test_inset_zooms_out_for_large_errors():
    """The inset half-width grows with the error (5 mm up to 2 mm... 4 mm, then 10, 25, ...), or is fixed."""
    ren = _renderer()
    assert [ren.inset_half_width_mm(e) for e in (0.0, 4.0, 4.1, 8.0, 15.0, 150.0)] == [5, 5, 10, 10, 25, 250]
    fixed = R.ArmRenderer(PATH, inset_half_mm=2.0)
    assert fixed.inset_half_width_mm(30.0) == 2.0


@pytest.mark.parametrize("kwargs, every, fps", [({}, 20, 50), ({"frame_skip": 10}, 2, 50), ({"frame_skip": 20}, 1, 50),
                                                ({"frame_skip": 100}, 1, 10), ({"render_every": 40}, 40, 25),
                                                ({"sim_dt": 5e-4}, 40, 50)])
def test_render_fps_is_real_time(kwargs, every, fps):
    """metadata["render_fps"] * render_every * control_dt == 1, and the frames of one trial in
    "rgb_array_list" mode played at render_fps last the trial's period (within one frame)."""
    env = TwoLinkDOBEnv(render_mode="rgb_array_list", render_size=(96, 64), **kwargs)
    assert env.render_every == every and env.metadata["render_fps"] == fps
    assert env.metadata["render_fps"] * env.render_every * env.control_dt == pytest.approx(1.0)
    assert TwoLinkDOBEnv.metadata["render_fps"] == 50  # per instance, the class default untouched
    env.reset(seed=0)
    frames = env.render()
    while True:
        *_, terminated, truncated, _ = env.step(np.zeros(2))
        if terminated or truncated:
            break
    frames += env.render()
    assert env.render() == []  # render() hands the frames over once
    assert abs(len(frames) / fps - env.task.period_s) <= 1.0 / fps + 1e-9
    assert len(frames) == env.steps_per_trial // every + 1


def test_record_video_plays_in_real_time(tmp_path):
    """gymnasium.wrappers.RecordVideo on a "rgb_array_list" env: a 2 s trial gives a 2 s video."""
    pytest.importorskip("moviepy")
    from gymnasium.wrappers import RecordVideo
    from moviepy import VideoFileClip

    env = gym.make(dolc_gym.ENV_ID, render_mode="rgb_array_list", render_size=(160, 96))
    env = RecordVideo(env, str(tmp_path / "videos"), episode_trigger=lambda i: True, disable_logger=True)
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*Trying to capture render frame.*")
        env.reset(seed=0)
        while True:
            *_, terminated, truncated, _ = env.step(np.zeros(2))
            if terminated or truncated:
                break
        assert len(env.recorded_frames) == 101
        env.close()
    (video,) = (tmp_path / "videos").glob("*.mp4")
    clip = VideoFileClip(str(video))
    try:
        assert clip.fps == 50 and abs(clip.duration - 2.0) <= 1.0 / 50 + 1e-9
    finally:
        clip.close()


def test_no_render_costs_nothing():
    """Without render_mode, no renderer is built and step/reset are the class methods (no per-step check)."""
    env = TwoLinkDOBEnv()
    assert env.render_view is None and "step" not in vars(env) and "reset" not in vars(env)
    assert TwoLinkDOBEnv(render_mode="rgb_array").render_view is not None
    assert "step" in vars(TwoLinkDOBEnv(render_mode="rgb_array_list"))
    venv = TwoLinkDOBVectorEnv(num_envs=2)
    assert venv.render_view is None and venv.render() is None
    with pytest.raises(ValueError, match="render_every"):
        TwoLinkDOBEnv(render_every=0)
    with pytest.raises(ValueError, match="render_arm"):
        TwoLinkDOBVectorEnv(num_envs=2, render_mode="rgb_array", render_arm=2)
    with pytest.raises(ValueError, match="render_mode"):
        TwoLinkDOBVectorEnv(num_envs=2, render_mode="human")


def test_render_is_fast_and_cached():
    """A frame takes a few ms; rendering an unchanged state again returns the cached frame."""
    env, f = _mid_trial_frame(steps=10)
    assert env.render() is f
    t0 = time.perf_counter()
    n = 30
    for _ in range(n):
        env.step(np.zeros(2))
        env.render()
    per_frame_ms = 1e3 * (time.perf_counter() - t0) / n
    assert per_frame_ms < 40, per_frame_ms  # ~3 ms on the 2-core reference machine; lenient under load


@pytest.mark.parametrize("record", [True, False])
def test_vector_env_renders_arm_like_the_single_env(record):
    """The vector env's frame of arm 1 equals the single env's frame for the same seed and parameters."""
    params = [P, P.with_tip_payload(1.5), P]
    venv = gym.make_vec(dolc_gym.ENV_ID, num_envs=3, vectorization_mode="vector_entry_point", render_mode="rgb_array",
                        render_arm=1, record=record, params=params, scenario="payload+coulomb",
                        autoreset_mode="disabled", render_size=(320, 180))
    env = TwoLinkDOBEnv(render_mode="rgb_array", record=record, params=params[1], scenario="payload+coulomb",
                        render_size=(320, 180))
    venv.reset(seed=10)
    env.reset(seed=11)  # sub-env i is seeded seed + i
    rng = np.random.default_rng(0)
    for k in range(400):
        a = rng.normal(scale=5.0, size=(3, 2))
        venv.step(a)
        env.step(a[1])
        if k % 50 == 49:
            np.testing.assert_array_equal(venv.render(), env.render())
    assert venv.metadata["render_fps"] == env.metadata["render_fps"] == 50


def test_demo_writes_a_gif(tmp_path):
    """``dolc-demo --video tmp.gif --trials 1`` writes a looping GIF of one real-time trial."""
    from PIL import Image

    path = tmp_path / "tmp.gif"
    demo_main(["--video", str(path), "--trials", "1", "--size", "160x90"])
    with Image.open(path) as im:
        assert im.size == (160, 90) and im.n_frames == 51  # 25 fps default for GIF: a frame every 40 ms
        assert im.info["duration"] == 40 and im.info.get("loop") == 0
    iio = pytest.importorskip("imageio.v3")
    assert iio.imread(path, index=None).shape[:3] == (51, 90, 160)


def test_demo_learn_video_is_side_by_side(tmp_path, capsys):
    """``dolc-demo --learn --trials 2 --video``: trial 1 beside trial 2, and the learning table."""
    from PIL import Image

    path = tmp_path / "learn.gif"
    demo_main(["--learn", "--trials", "2", "--video", str(path), "--size", "128x64", "--fps", "10"])
    with Image.open(path) as im:
        assert im.size == (256, 64) and im.n_frames == 21 and im.info["duration"] == 100
    out = capsys.readouterr().out
    assert "| 1 | 11.733 |" in out and "| 2 | 8.827 |" in out  # the README's reproduction, trials 1 and 2

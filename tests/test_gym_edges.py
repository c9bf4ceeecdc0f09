"""Gymnasium edges (issue 23, item 6): ``gym.make``'s TimeLimit and ``spec.max_episode_steps`` follow the
trial's settings (``frame_skip``, ``period_s``, ``sim_dt``), ``TimeAwareObservation`` counts the trial's
own steps, and ``RecordVideo`` on a ``"rgb_array"`` env plays in real time."""

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.wrappers import TimeAwareObservation, TimeLimit

import dolc_gym
from dolc_gym.envs import TwoLinkDOBEnv
from dolc_gym.registration import trial_steps

ZERO = np.zeros(2)


def time_limits(env):
    """The ``_max_episode_steps`` of every TimeLimit in ``env``'s wrapper chain, outermost first."""
    out = []
    while isinstance(env, gym.Wrapper):
        if isinstance(env, TimeLimit):
            out.append(env._max_episode_steps)
        env = env.env
    return out


def run_episode(env, seed=0):
    """(steps, last obs, terminated, truncated, last info) of one episode with zero torque."""
    env.reset(seed=seed)
    k = 0
    while True:
        obs, _, terminated, truncated, info = env.step(ZERO)
        k += 1
        if terminated or truncated:
            return k, obs, terminated, truncated, info


@pytest.mark.parametrize("kwargs, steps", [({}, 2000), ({"frame_skip": 10}, 200), ({"frame_skip": 100}, 20),
                                           ({"period_s": 4.0}, 4000), ({"sim_dt": 5e-4}, 4000),
                                           ({"period_s": 4.0, "frame_skip": 2}, 2000)])
def test_spec_max_episode_steps_is_the_trial_length(kwargs, steps):
    env = gym.make(dolc_gym.ENV_ID, **kwargs)
    assert env.spec.max_episode_steps == steps == trial_steps(**kwargs) == env.unwrapped.steps_per_trial
    assert time_limits(env) == [steps]  # one TimeLimit, the trial's
    # the spec rebuilds the same env and limit
    again = gym.make(env.spec)
    assert again.spec.max_episode_steps == steps and again.unwrapped.config() == env.unwrapped.config()


def test_explicit_max_episode_steps_wins():
    env = gym.make(dolc_gym.ENV_ID, frame_skip=10, max_episode_steps=50)
    assert env.spec.max_episode_steps == 50 and time_limits(env) == [50, 200]
    k, _, terminated, truncated, info = run_episode(env)
    assert (k, terminated, truncated) == (50, False, True) and "trial_metrics" not in info  # cut by the user's limit
    longer = gym.make(dolc_gym.ENV_ID, frame_skip=10, max_episode_steps=500)
    assert longer.spec.max_episode_steps == 500
    k, _, _, truncated, info = run_episode(longer)
    assert (k, truncated) == (200, True) and "trial_metrics" in info  # the trial ends first
    # -1: no Gymnasium TimeLimit; the trial's own limit (where the env truncates anyway) stays
    assert time_limits(gym.make(dolc_gym.ENV_ID, frame_skip=10, max_episode_steps=-1)) == [200]
    assert dolc_gym.make_env(frame_skip=10).spec.max_episode_steps == 200
    assert dolc_gym.make_env(frame_skip=10, max_episode_steps=50).spec.max_episode_steps == 50


@pytest.mark.parametrize("normalize_time", [True, False])
def test_time_aware_observation_reaches_the_end_at_the_trials_last_step(normalize_time):
    """frame_skip=10: 200 agent steps; the time feature is k / 200 (or k) and is exactly 1.0 (200) at the
    last step, where the episode truncates at the trial's end (with its trial_metrics)."""
    env = TimeAwareObservation(gym.make(dolc_gym.ENV_ID, frame_skip=10), normalize_time=normalize_time)
    assert env.max_timesteps == 200
    obs, _ = env.reset(seed=0)
    assert obs.shape == (15,) and obs[-1] == 0
    times = []
    while True:
        obs, _, terminated, truncated, info = env.step(ZERO)
        times.append(float(obs[-1]))
        if terminated or truncated:
            break
    assert (len(times), terminated, truncated) == (200, False, True)
    assert "trial_metrics" in info and info["step"] == 2000 and info["time_s"] == pytest.approx(2.0)
    end = 1.0 if normalize_time else 200
    assert times[-1] == end and max(times) == end
    assert times[99] == pytest.approx(end / 2)
    assert np.all(np.diff(times) > 0)


def test_longer_trials_are_not_cut():
    """period_s=4 (4000 steps at 1 kHz): plain gym.make runs the whole trial (it was cut at 2000)."""
    k, _, _, truncated, info = run_episode(gym.make(dolc_gym.ENV_ID, period_s=4.0))
    assert (k, truncated) == (4000, True) and "trial_metrics" in info


def test_vector_paths_keep_working():
    """make_vec: the sync sub-envs carry the trial's limit; the native vector env ends at the trial's end."""
    sync = gym.make_vec(dolc_gym.ENV_ID, num_envs=2, vectorization_mode="sync", frame_skip=10)
    assert [e.spec.max_episode_steps for e in sync.envs] == [200, 200]
    sync.reset(seed=0)
    ends = [sync.step(np.zeros((2, 2)))[3].all() for _ in range(200)]
    assert ends.index(True) == 199
    sync.close()
    native = gym.make_vec(dolc_gym.ENV_ID, num_envs=2, vectorization_mode="vector_entry_point", frame_skip=10)
    native.reset(seed=0)
    ends = [native.step(np.zeros((2, 2)))[3].all() for _ in range(200)]
    assert ends.index(True) == 199
    native.close()


@pytest.mark.parametrize("kwargs, fps", [({}, 1000), ({"frame_skip": 10}, 100), ({"frame_skip": 20}, 50)])
def test_rgb_array_render_fps_is_the_agent_step_rate(kwargs, fps):
    env = gym.make(dolc_gym.ENV_ID, render_mode="rgb_array", render_size=(96, 64), **kwargs)
    assert env.metadata["render_fps"] == fps == round(1.0 / env.unwrapped.control_dt)
    # the env itself keeps the rate of frames taken every render_every steps (rgb_array_list, dolc-demo)
    assert env.unwrapped.metadata["render_fps"] * env.unwrapped.render_every * env.unwrapped.control_dt == \
        pytest.approx(1.0)
    assert TwoLinkDOBEnv.metadata["render_fps"] == 50
    # an explicit render_every: the caller takes a frame every render_every steps (dolc-demo)
    assert gym.make(dolc_gym.ENV_ID, render_mode="rgb_array", render_every=40, render_size=(96, 64),
                    **kwargs).metadata["render_fps"] == pytest.approx(fps / 40)
    assert gym.make(dolc_gym.ENV_ID, render_mode="rgb_array_list", render_size=(96, 64),
                    **kwargs).metadata["render_fps"] == env.unwrapped.metadata["render_fps"]


@pytest.mark.parametrize("kwargs, size", [({"frame_skip": 1, "period_s": 0.5}, (128, 72)),
                                          ({"frame_skip": 10}, (768, 432))])
def test_record_video_of_an_rgb_array_env_lasts_the_trial(tmp_path, kwargs, size):
    """RecordVideo (a frame per step at the env's render_fps) on plain gym.make(render_mode="rgb_array"):
    the file lasts the simulated trial (at the 50 fps of before: 20x (1 kHz) or 2x (frame_skip 10) longer)."""
    pytest.importorskip("moviepy")
    from moviepy import VideoFileClip

    env = gym.make(dolc_gym.ENV_ID, render_mode="rgb_array", render_size=size, **kwargs)
    period, fps = env.unwrapped.task.period_s, 1000 / kwargs["frame_skip"]
    env = gym.wrappers.RecordVideo(env, str(tmp_path / "videos"), episode_trigger=lambda i: True, disable_logger=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # moviepy and Gymnasium notes
        k, *_ = run_episode(env)
        assert len(env.recorded_frames) == k + 1 == round(period * fps) + 1
        env.close()
    (video,) = (tmp_path / "videos").glob("*.mp4")
    clip = VideoFileClip(str(video))
    try:
        assert clip.fps == fps and tuple(clip.size) == size
        assert abs(clip.duration - period) <= 1.0 / fps + 1e-9
    finally:
        clip.close()


def test_renderer_boxes_give_the_whole_frame_pixels():
    """The renderer draws only the boxes that change (the arm and path, the inset, the plot) on the
    reduced background: the frame equals the one drawn whole at 2x."""
    env = TwoLinkDOBEnv(render_mode="rgb_array", scenario="payload+external")
    env.reset(seed=0)
    ren = env.render_view.renderer
    rng = np.random.default_rng(1)
    boxes = []
    box_of = ren._moving_box
    for k in range(1200):
        env.step(rng.normal(scale=30.0, size=2))
        if k % 150 == 149:
            ren._moving_box = lambda *a: boxes.append(box_of(*a)) or boxes[-1]
            fast = env.render()
            ren._moving_box = lambda *a: None  # the whole-frame path
            env.render_view._key = None  # not the cached frame
            whole = env.render()
            ren._moving_box = box_of
            np.testing.assert_array_equal(fast, whole)
    assert len(boxes) == 8 and sum(b is not None for b in boxes) >= 6  # most frames took the boxes

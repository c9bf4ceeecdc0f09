"""Roll out one trial of each base configuration with zero feed-forward and print its metrics.

Usage: ``dolc-demo [--seed S] [--version]`` (also ``python -m bench.demo``; ``python -m dolc_gym``
prints the table alone, from the env package).
Configurations: feedback + DOB with the smooth and constant time laws (the paper's first trial,
before any learning) and feedback alone (no DOB).

Videos (real time: a frame every ``render_every`` steps, played at the env's ``render_fps``)::

    dolc-demo --video out.mp4                # one trial, feedback + DOB, zero feed-forward
    dolc-demo --video out.gif --trials 3     # three consecutive trials (.gif: Pillow; .mp4: imageio-ffmpeg)
    dolc-demo --learn --trials 20 --video learning.gif --size 480x240 --fps 10
                                             # the paper's learning law (eq. 16): trial 1 beside trial 20

``--scenario`` picks the scenario, ``--size WxH`` the frame (per pane with ``--learn``), ``--fps``
the frame rate (GIF delays are whole centiseconds: use 10, 20, 25 or 50).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Sequence, cast

import gymnasium as gym
import numpy as np

from dolc_gym import ENV_ID
from dolc_gym.cli import UsageError, make_parser, run

if TYPE_CHECKING:
    from dolc_gym.envs.two_link_dob import TwoLinkDOBEnv

# ------------------------------------------------------------------------------------- videos
def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"size must be WIDTHxHEIGHT in pixels, e.g. 768x432, got {text!r}") from None
    if w < 64 or h < 48:
        raise argparse.ArgumentTypeError(f"size must be at least 64x48, got {text!r}")
    return w, h


def render_every_for(fps: float, **env_kwargs: Any) -> int:
    """Agent steps per frame for a real-time video at about ``fps`` frames per second."""
    from dolc_gym.sim import SimSettings

    if not fps > 0:
        raise ValueError(f"fps must be positive, got {fps!r}")
    return max(1, round(1.0 / (fps * SimSettings.build(**env_kwargs).control_dt)))


def _base_env(env: gym.Env) -> TwoLinkDOBEnv:
    """The :class:`~dolc_gym.envs.two_link_dob.TwoLinkDOBEnv` under the wrappers of ``gym.make(ENV_ID)``
    (``gym.Env.unwrapped`` is typed as a plain ``gym.Env``)."""
    return cast("TwoLinkDOBEnv", env.unwrapped)


def run_and_record(env: gym.Env, n_trials: int, record: Callable[[int], bool], seed: int | None = 0,
                   agent: Any = None) -> tuple[list[list[np.ndarray]], list[dict[str, Any]]]:
    """Run ``n_trials`` trials of an ``rgb_array`` env; frames (at reset and every ``render_every``
    agent steps) of the trials ``k`` (0-based) with ``record(k)``. ``agent``: a
    :class:`baselines.agent.Agent`, or ``None`` for zero feed-forward. Returns the frames per trial
    (empty lists for unrecorded trials) and each trial's ``trial_metrics``."""
    every = _base_env(env).render_every
    zero = np.zeros(2)
    frames: list[list[np.ndarray]] = []
    metrics: list[dict[str, Any]] = []
    for k in range(n_trials):
        obs, info = env.reset(seed=seed if k == 0 else None)
        if agent is not None:
            agent.begin_trial(info)
        rec = record(k)
        # rgb_array mode: render() returns one (H, W, 3) frame (gymnasium types it for every mode)
        shots = [cast(np.ndarray, env.render())] if rec else []
        n = 0
        while True:
            obs, _, terminated, truncated, info = env.step(zero if agent is None else agent.act(obs, info))
            n += 1
            if rec and (n % every == 0 or terminated):
                shots.append(cast(np.ndarray, env.render()))
            if terminated or truncated:
                break
        if agent is not None:
            agent.end_trial(obs, info)
        frames.append(shots)
        metrics.append(info["trial_metrics"])
    return frames, metrics


def write_video(path: str | Path, frames: list[np.ndarray], fps: float) -> Path:
    """Write ``frames`` ((H, W, 3) uint8) to ``path``: ``.gif`` with Pillow (one shared 128-colour
    palette, looping), anything else (``.mp4``, ``.webm``, ...) with imageio and its ffmpeg plugin."""
    path = Path(path)
    if not frames:
        raise ValueError("no frames to write")
    path.parent.mkdir(parents=True, exist_ok=True)
    if path.suffix.lower() == ".gif":
        from PIL import Image

        step = max(1, len(frames) // 8)
        sample = Image.fromarray(np.concatenate(frames[::step], axis=0))
        palette = sample.quantize(colors=128, method=Image.Quantize.MEDIANCUT)
        images = [Image.fromarray(f).quantize(palette=palette, dither=Image.Dither.NONE) for f in frames]
        images[0].save(path, save_all=True, append_images=images[1:], duration=round(1000.0 / fps), loop=0)
        return path
    try:
        import imageio.v2 as imageio
    except ImportError as e:  # pragma: no cover - depends on the install
        raise RuntimeError(f"writing {path.suffix} needs imageio and imageio-ffmpeg "
                           "(pip install imageio imageio-ffmpeg); .gif needs only Pillow") from e
    writer = imageio.get_writer(path, fps=fps, macro_block_size=2, quality=8)
    with writer:  # (not `as w`: imageio's stub types __enter__ as returning the Reader/Writer base class)
        for f in frames:
            writer.append_data(f)
    return path


def record_demo(path: str | Path, n_trials: int = 1, seed: int = 0, scenario: str = "nominal",
                size: tuple[int, int] = (768, 432), fps: float = 50.0) -> list[dict[str, Any]]:
    """Record ``n_trials`` consecutive trials of feedback + DOB with zero feed-forward into ``path``."""
    kw: dict[str, Any] = {"scenario": scenario}
    env = gym.make(ENV_ID, render_mode="rgb_array", render_size=size, render_every=render_every_for(fps, **kw), **kw)
    view = _base_env(env).render_view
    assert view is not None  # built for a render mode
    view.label = "feedback + DOB, zero feed-forward"
    frames, metrics = run_and_record(env, n_trials, lambda k: True, seed=seed)
    write_video(path, [f for shots in frames for f in shots], env.metadata["render_fps"])
    env.close()
    return metrics


def record_learning(path: str | Path | None, n_trials: int = 20, seed: int = 0, scenario: str = "nominal",
                    size: tuple[int, int] = (480, 240), fps: float = 10.0) -> list[dict[str, Any]]:
    """The paper's learning law (:class:`baselines.RepetitiveLearningController`, eq. 16, Kl = 20)
    for ``n_trials`` trials; with ``path``, a video of trial 1 (left) beside trial ``n_trials``."""
    from baselines import RepetitiveLearningController
    from dolc_gym.render import side_by_side

    kw: dict[str, Any] = {"scenario": scenario}
    mode = "rgb_array" if path is not None else None
    env = gym.make(ENV_ID, render_mode=mode, render_size=size, render_every=render_every_for(fps, **kw), **kw)
    if path is not None:
        view = _base_env(env).render_view
        assert view is not None  # built for a render mode
        view.label = "learning law eq. (16), Kl = 20"
    last = n_trials - 1
    frames, metrics = run_and_record(env, n_trials, lambda k: path is not None and k in (0, last), seed=seed,
                                     agent=RepetitiveLearningController())
    if path is not None:
        first, final = frames[0], frames[last]
        n = min(len(first), len(final))  # equal unless a trial diverged
        write_video(path, [side_by_side([first[i], final[i]]) for i in range(n)], env.metadata["render_fps"])
    env.close()
    return metrics


#: The video formats ``--video`` writes: ``.gif`` with Pillow, the others with imageio's ffmpeg plugin.
VIDEO_SUFFIXES = (".gif", ".mp4", ".webm", ".mkv", ".mov", ".avi")


def _video_path(text: str) -> str:
    """``--video PATH``, checked before anything is simulated: a known format, and its writer installed."""
    import importlib.util

    suffix = Path(text).suffix.lower()
    if suffix not in VIDEO_SUFFIXES:
        raise argparse.ArgumentTypeError(f"{text!r}: the video format is named by the suffix, one of "
                                         f"{', '.join(VIDEO_SUFFIXES)}")
    if suffix != ".gif" and importlib.util.find_spec("imageio") is None:
        raise argparse.ArgumentTypeError(f"{text!r}: {suffix} needs imageio and imageio-ffmpeg (pip install "
                                         "imageio imageio-ffmpeg); .gif needs only Pillow")
    return text


def main(argv: list[str] | None = None) -> int:
    """Print a Markdown table of one-trial metrics for every configuration in :data:`CONFIGS`; or record
    a video (``--video``), or run the learning controller (``--learn``); see the module docstring."""
    return run("dolc-demo", _main, argv)


def _main(argv: Sequence[str] | None) -> None:
    ap = make_parser("dolc-demo", __doc__ or "")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--video", metavar="PATH", type=_video_path,
                    help=f"record a video ({', '.join(VIDEO_SUFFIXES)}) instead of the table")
    ap.add_argument("--trials", type=int, default=None,
                    help="trials to run: recorded one after another (default 1), or with --learn the last one "
                         "shown beside the first (default 20)")
    ap.add_argument("--learn", action="store_true",
                    help="run the paper's learning controller (eq. 16); with --video, trial 1 beside the last")
    ap.add_argument("--scenario", default="nominal", help="scenario (default nominal)")
    ap.add_argument("--size", type=_size, default=None,
                    help="frame WIDTHxHEIGHT in pixels (per pane with --learn); default 768x432, 480x240 with --learn")
    ap.add_argument("--fps", type=float, default=None,
                    help="frames per second of the real-time video; default 50 (.gif: 25; --learn: 10)")
    args = ap.parse_args(argv)
    if args.trials is not None and args.trials < 1:
        raise UsageError("--trials must be at least 1")
    t0 = time.perf_counter()
    if args.learn:
        n = args.trials or 20
        fps = args.fps or 10.0
        metrics = record_learning(args.video, n, args.seed, args.scenario, args.size or (480, 240), fps)
        print("| trial | Cartesian RMS (mm) | max (mm) |")
        print("|---:|---:|---:|")
        for k, m in enumerate(metrics, start=1):
            print(f"| {k} | {1e3 * m['cartesian_rms_m']:.3f} | {1e3 * m['cartesian_max_m']:.3f} |")
        where = f"; video {args.video} (trial 1 | trial {n})" if args.video else ""
        print(f"\n(learning law eq. 16, Kl = 20; {args.scenario}; {time.perf_counter() - t0:.1f} s wall{where})")
        return
    if args.video:
        n = args.trials or 1
        fps = args.fps or (25.0 if args.video.lower().endswith(".gif") else 50.0)
        metrics = record_demo(args.video, n, args.seed, args.scenario, args.size or (768, 432), fps)
        rms = ", ".join(f"{1e3 * m['cartesian_rms_m']:.3f}" for m in metrics)
        print(f"wrote {args.video}: {n} trial(s) of feedback + DOB, zero feed-forward, {args.scenario}; "
              f"Cartesian RMS {rms} mm; {time.perf_counter() - t0:.1f} s wall")
        return
    from dolc_gym.selfcheck import print_table

    print_table(args.seed)
    print(f"({time.perf_counter() - t0:.1f} s wall)")

if __name__ == "__main__":
    raise SystemExit(main())

"""Shared fixtures."""

import gymnasium as gym
import numpy as np
import pytest

import dolc_gym


def run_trial(env, action_fn=None):
    """Step ``env`` to the end of the trial; return the list of (obs, reward, info) per step."""
    steps = []
    zero = np.zeros(2)
    while True:
        a = zero if action_fn is None else action_fn(len(steps))
        obs, reward, terminated, truncated, info = env.step(a)
        steps.append((obs, reward, info))
        if terminated or truncated:
            return steps, terminated, truncated


@pytest.fixture
def make_env():
    """Factory for environments made through ``gymnasium.make``; closes them afterwards."""
    made = []

    def _make(**kwargs):
        env = gym.make(dolc_gym.ENV_ID, **kwargs)
        made.append(env)
        return env

    yield _make
    for env in made:
        env.close()

"""The simulator is sealed behind BatchSim: the envs and the renderer use its accessors only."""

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "dolc_gym"


@pytest.mark.parametrize("path", ["envs/two_link_dob.py", "envs/two_link_dob_vector.py", "render.py"])
def test_env_modules_do_not_reach_into_the_kernel(path):
    """No import of dolc_gym.loop (the kernel's row layouts) and no private names of other modules."""
    tree = ast.parse((ROOT / path).read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            assert not mod.endswith("loop") and not any(a.name == "loop" for a in node.names), f"{path} imports loop"
            assert not any(a.name.startswith("_") and a.name != "__version__" for a in node.names), \
                f"{path} imports a private name from {mod}: {[a.name for a in node.names]}"
        if isinstance(node, ast.Import):
            assert not any(a.name.endswith(".loop") for a in node.names)


def test_held_arms_are_a_named_state():
    """The vector env freezes ended arms through BatchSim.step(hold=...), a named kernel state."""
    import numpy as np

    from dolc_gym import loop as L
    from dolc_gym.sim import BatchSim, SimSettings

    sim = BatchSim(SimSettings.build(frame_skip=10), 2)
    rng = np.random.default_rng(0)
    for b in range(2):
        sim.draw(b, sim.settings.scenario.draw_constants(rng), rng)
    sim.start_trial(np.arange(2), at_rest=True)
    sim.set_feedforward(np.full((2, 2), 5.0))
    before = sim.state[1].copy()
    sim.step(10, hold=np.array([False, True]))
    assert np.array_equal(sim.state[1], before) and sim.sample_index.tolist() == [10, 0]
    assert sim.running().tolist() == [True, True] and L.STATUS_HELD not in sim.status

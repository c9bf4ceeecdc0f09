"""A run directory is one bound set of files (:mod:`train.rundir`): the attacks of issue 25 items 1-2.

Each case replaces or edits one file of a genuine run directory, as a user or a copy mistake would,
and checks the manifest refuses it naming the file; and that ``dolc-bench --resume --pretrained``
never reuses units computed from another base.
"""

import shutil

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")

from rundir_edits import edit_json, edit_yaml, rebind  # noqa: E402

from baselines.agent import CheckpointError  # noqa: E402
from bench.cli import main as bench_main  # noqa: E402
from train.agents import ResidualPolicyAgent  # noqa: E402
from train.residual import TrainArgs, train_run  # noqa: E402
from train.rundir import AGENT_FILES, BASE_FILE, MANIFEST_FILE, identity_hash, verify_manifest  # noqa: E402

TINY = ["policy_kwargs.net_arch=[16,16]", "n_steps=200", "batch_size=50", "n_epochs=1"]


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    """Two hybrid runs (PPO on the learning controller) of different seeds: two different learnt bases."""
    root = tmp_path_factory.mktemp("runs")
    return [train_run(TrainArgs(algo="ppo", variant="hybrid", trials=2, seed=s, runs_dir=str(root), progress=False,
                                override=TINY, greedy=False)).run_dir for s in (1, 2)]


def _copy(src, tmp_path, name="run"):
    return shutil.copytree(src, tmp_path / name)


def test_a_genuine_run_directory_is_bound_and_loads(two_runs):
    files = verify_manifest(two_runs[0])
    assert set(files) == {n for n in AGENT_FILES if (two_runs[0] / n).is_file()} >= {"config.yaml", "agent.json",
                                                                                      "policy.pt", "base.npz"}
    ResidualPolicyAgent.load(two_runs[0])


ATTACKS = {
    "another_runs_base": (lambda d, other: shutil.copy(other / BASE_FILE, d / BASE_FILE), "base.npz"),
    "edited_residual_gate": (lambda d, other: edit_json(d / "agent.json", lambda c: c.update(residual_gate=0.0)),
                             "agent.json"),
    "timing_erased_and_rate_changed": (
        lambda d, other: (edit_json(d / "agent.json", lambda c: c.update(env_timing=None)),
                          edit_yaml(d / "config.yaml", lambda c: c["env_kwargs"].update(frame_skip=1))),
        r"(agent\.json|config\.yaml)"),
    "policy_grafted_with_its_agent_json": (
        lambda d, other: [shutil.copy(other / n, d / n) for n in ("policy.pt", "agent.json")], r"(policy\.pt|agent\.json)"),
    "manifest_removed_from_a_format_4_dir": (lambda d, other: (d / MANIFEST_FILE).unlink(), "manifest.json"),
}


@pytest.mark.parametrize("case", list(ATTACKS))
def test_a_replaced_or_edited_file_is_refused_naming_it(two_runs, tmp_path, case):
    d = _copy(two_runs[0], tmp_path)
    attack, name = ATTACKS[case]
    attack(d, two_runs[1])
    with pytest.raises(CheckpointError, match=name):
        ResidualPolicyAgent.load(d)


def test_the_identity_hash_covers_every_agent_file(two_runs, tmp_path):
    d = _copy(two_runs[0], tmp_path)
    h0 = identity_hash(d)
    shutil.copy(two_runs[1] / BASE_FILE, d / BASE_FILE)
    assert identity_hash(d) != h0
    assert identity_hash(two_runs[0]) == h0  # deterministic, the copy's path is not part of it


def test_resume_after_replacing_the_base_never_mixes_two_bases(two_runs, tmp_path, capsys):
    """Issue 25 item 1: ``--resume --pretrained`` after replacing the run's base.npz is refused up front
    (the files no longer match the manifest), and with the manifest re-written the old units are
    recomputed (the base is part of their identity), never kept beside new ones."""
    d = _copy(two_runs[0], tmp_path)
    argv = ["--methods", "pretrained", "--pretrained", str(d), "--scenarios", "nominal", "--seeds", "2", "--trials",
            "2", "--workers", "1", "--quiet", "--no-plots", "--results-dir", str(tmp_path / "res"), "--name", "p"]
    assert bench_main(argv) == 0
    first = (tmp_path / "res" / "p" / "per_trial.csv").read_text()
    shutil.copy(two_runs[1] / BASE_FILE, d / BASE_FILE)
    capsys.readouterr()
    assert bench_main(argv + ["--resume"]) == 2
    err = capsys.readouterr().err
    assert "base.npz" in err and "changed since the run wrote it" in err and len(err.strip().splitlines()) == 1
    from train.rundir import write_manifest

    write_manifest(d)  # bound again, now around the other base
    assert bench_main(argv + ["--resume"]) == 0
    second = (tmp_path / "res" / "p" / "per_trial.csv").read_text()
    assert second != first  # every unit recomputed with the other base
    import pandas as pd

    df = pd.read_csv(tmp_path / "res" / "p" / "per_trial.csv")
    clean = tmp_path / "clean"
    assert bench_main([*argv[:-4], "--results-dir", str(clean), "--name", "p"]) == 0
    ref = pd.read_csv(clean / "p" / "per_trial.csv")
    np.testing.assert_array_equal(df["cartesian_rms_m"].to_numpy(), ref["cartesian_rms_m"].to_numpy())


# -- resource bombs, refused before anything is allocated (issue 25 item 3) ----------------------------------
def test_a_huge_described_network_is_refused_before_it_is_built(two_runs, tmp_path):
    import time

    d = _copy(two_runs[0], tmp_path)
    edit_json(d / "agent.json", lambda c: c["policy"]["kwargs"].update(net_arch=[12000, 12000]))
    rebind(d)
    t0 = time.perf_counter()
    with pytest.raises(CheckpointError, match=r"net_arch: describes at least 144\d+ weights"):
        ResidualPolicyAgent.load(d)
    assert time.perf_counter() - t0 < 5.0


def test_a_compressed_policy_archive_is_refused_unread(two_runs, tmp_path):
    import zipfile

    d = _copy(two_runs[0], tmp_path)
    with zipfile.ZipFile(d / "policy.pt", "w", compression=zipfile.ZIP_DEFLATED) as z:
        z.writestr("archive/data/0", bytes(64 * 2**20))  # 64 MiB of zeros in ~64 kB
    rebind(d)
    assert (d / "policy.pt").stat().st_size < 2**20
    with pytest.raises(CheckpointError, match="compressed records"):
        ResidualPolicyAgent.load(d)


def test_non_finite_weights_are_refused_at_load(two_runs, tmp_path):
    import torch

    d = _copy(two_runs[0], tmp_path)
    state = torch.load(d / "policy.pt", weights_only=True)
    name = next(k for k, v in state.items() if v.is_floating_point())
    state[name] = state[name].clone().fill_(float("nan"))
    torch.save(state, d / "policy.pt")
    rebind(d)
    with pytest.raises(CheckpointError, match=r"non-finite weights in \['" + name.replace(".", r"\.")):
        ResidualPolicyAgent.load(d)


def test_a_deeply_nested_agent_json_is_one_clear_error(two_runs, tmp_path):
    d = _copy(two_runs[0], tmp_path)
    (d / "agent.json").write_text("[" * 100_000 + "]" * 100_000)
    from train.rundir import write_manifest

    write_manifest(d)
    with pytest.raises(CheckpointError, match="nested too deeply"):
        ResidualPolicyAgent.load(d)

"""The Ray backend: the same result files, byte for byte, as the process pool (local Ray, 2 CPUs)."""

import json

import pytest

pytest.importorskip("ray")

from bench.cli import main  # noqa: E402

TINY = ["--methods", "fb_dob,rlc,ilc_norm_opt,oracle", "--scenarios", "nominal,payload", "--seeds", "2",
        "--trials", "2", "--frame-skip", "10", "--quiet", "--no-plots", "--workers", "2"]


def test_ray_backend_equals_process_backend_and_resumes(tmp_path):
    """per_trial.csv is byte-identical between --backend process and --backend ray; the Ray run's
    units are verified by a resume (nothing re-run) and its config names the backend."""
    assert main([*TINY, "--results-dir", str(tmp_path), "--name", "proc"]) == 0
    assert main([*TINY, "--results-dir", str(tmp_path), "--name", "ray", "--backend", "ray"]) == 0
    assert (tmp_path / "ray" / "per_trial.csv").read_bytes() == (tmp_path / "proc" / "per_trial.csv").read_bytes()
    assert json.loads((tmp_path / "ray" / "config.json").read_text())["backend"] == "ray"
    units = sorted((tmp_path / "ray" / "units").glob("*.json"))
    assert len(units) == 4 * 2 * 2
    stamps = [u.stat().st_mtime_ns for u in units]
    assert main([*TINY, "--results-dir", str(tmp_path), "--name", "ray", "--resume"]) == 0
    assert [u.stat().st_mtime_ns for u in units] == stamps  # every unit valid: nothing recomputed


def test_address_needs_the_ray_backend(tmp_path, capsys):
    assert main([*TINY, "--results-dir", str(tmp_path), "--address", "auto"]) == 2
    assert "--address needs --backend ray" in capsys.readouterr().err

"""Edits of a run directory's files, as a user (or a forger) would make them: shared by the run-directory tests."""

import hashlib
import json

import yaml

from train.rundir import POLICY_FILE, write_manifest


def edit_json(path, fn):
    """Apply ``fn`` to the JSON document in ``path`` and write it back."""
    d = json.loads(path.read_text())
    fn(d)
    path.write_text(json.dumps(d))


def edit_yaml(path, fn):
    """Apply ``fn`` to the YAML mapping in ``path`` and write it back."""
    d = yaml.safe_load(path.read_text())
    fn(d)
    path.write_text(yaml.safe_dump(d))


def rehash(run_dir):
    """Make ``agent.json``'s ``policy.sha256`` match ``policy.pt`` again."""
    sha = hashlib.sha256((run_dir / POLICY_FILE).read_bytes()).hexdigest()
    edit_json(run_dir / "agent.json", lambda d: d["policy"].__setitem__("sha256", sha))


def rebind(run_dir):
    """Make the policy hash and the manifest agree with the files again (a forger's full edit)."""
    rehash(run_dir)
    write_manifest(run_dir)

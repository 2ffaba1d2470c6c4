"""The `python -m sydebo` entry points, run as a user runs them."""

import json
import subprocess
import sys

import numpy as np
import pytest


def test_demo_writes_a_run_folder_and_says_where(tmp_path):
    out = tmp_path / "demo"
    done = subprocess.run([sys.executable, "-m", "sydebo", "demo", "--out", str(out), "--batch", "4", "--horizon", "1.5"],
                          capture_output=True, text=True, timeout=300, check=True)
    assert str(out.resolve()) in done.stdout
    rollout = np.load(out / "rollout.npz")
    assert rollout["x"].shape == (4, 151, 14) and rollout["tau"].shape == (4, 150, 7)
    meta = json.loads((out / "run.json").read_text())
    assert meta["config"]["batch"] == 4
    # The controller really drives the simulated arms to their goals.
    assert np.abs(rollout["x"][:, -1, :7] - rollout["q_goal"]).max() < 0.05
    assert np.abs(rollout["x"][:, 0, :7]).max() == 0.0


@pytest.mark.parametrize("flag", [["--batch", "0"], ["--dt", "-1"]])
def test_demo_rejects_bad_arguments(flag):
    done = subprocess.run([sys.executable, "-m", "sydebo", "demo", *flag], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "must be" in done.stderr

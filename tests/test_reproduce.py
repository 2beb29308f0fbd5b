"""experiments.reproduce: the study's plan, without running it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from torch.utils.tensorboard import SummaryWriter

from experiments import reproduce


def test_small_plan_covers_the_study_and_skips_what_exists(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    scale = reproduce.SCALES["small"]
    steps = reproduce.plan(scale, python="python")
    names = [s.name for s in steps]
    n_train = len(reproduce.TASKS) * len(reproduce.AGENTS) * len(scale.seeds)
    assert len(steps) == 6 + 6 + 6 + n_train + 3 + 1
    assert sum(n.startswith("train PPO") for n in names) == n_train
    assert steps[-1].argv()[2:4] == ["experiments.report", "runs/small"]
    hsfa_train = next(s for s in steps if s.name.startswith("train PPO + hsfa on WallGap"))
    argv = hsfa_train.argv()
    assert argv[argv.index("--model") + 1] == "models/small/wallgap_hsfa.pt"
    assert "--precompute-features" in argv and "--resume" in argv
    analyses = {
        s.name: s.argv() for s in steps if s.name.startswith(("analyze hsfa", "analyze pca"))
    }
    assert "--per-layer" in analyses["analyze hsfa on wallgap"]  # the report's per-layer table
    assert "--per-layer" not in analyses["analyze pca on wallgap"]

    text = reproduce.describe(scale, steps)
    assert "0 already done" in text and "expected time" in text
    first = steps[0].output
    first.parent.mkdir(parents=True)
    first.write_bytes(b"")
    again = reproduce.plan(scale, python="python")
    assert again[0].done and not again[1].done
    assert "1 already done" in reproduce.describe(scale, again)
    assert not again[-1].done  # the report is always rewritten


def test_paper_scale_matches_the_paper():
    scale = reproduce.SCALES["paper"]
    assert scale.frames == 80_000 and len(scale.seeds) == 5
    assert scale.train_steps["StarMazeArm"] == 1_000_000
    assert scale.train_steps["FourColoredRooms"] == 2_000_000
    total = sum(s.seconds for s in reproduce.plan(scale, python="python"))
    assert total > 86400  # honest: days on a CPU


def test_naturecnn_analysis_uses_the_best_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    scale = reproduce.SCALES["small"]
    for seed, final in [(0, 900.0), (1, 300.0)]:
        writer = SummaryWriter(f"runs/small/StarMazeArm_naturecnn_s{seed}/tb")
        for step, value in zip([128, 256], [1000.0, final], strict=True):
            writer.add_scalar("rollout/ep_len_mean", value, step)
        writer.close()
    step = next(s for s in reproduce.plan(scale, python="python") if "NatureCNN" in s.name)
    argv = step.argv()  # resolved when the step starts
    assert Path(argv[argv.index("--model") + 1]).name == "StarMazeArm_naturecnn_s1"
    wallgap = [s for s in reproduce.plan(scale, python="python") if "NatureCNN" in s.name][1]
    with pytest.raises(FileNotFoundError, match="no naturecnn run on WallGap"):
        wallgap.argv()
    assert np.isfinite(step.seconds)

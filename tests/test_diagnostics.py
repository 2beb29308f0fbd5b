"""A run can be diagnosed and replayed: independent environment seeds, per-update diagnostics
kept in curve.json, and the same curve and weights from the same seed."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from stable_baselines3 import PPO

from agents import DIAGNOSTIC_TAGS, FlooredAdvantageBuffer, env_seeds, seed_envs
from envs.dataset import write_dataset
from envs.walk import collect
from experiments import diagnose, report, train
from experiments.evaluate import run_verdict
from experiments.registry import TASKS
from experiments.runs.files import RunFiles, find_runs, variant_label
from experiments.runs.vec_env import make_env

ENV = "MiniWorld-StarMazeArm-v0"
# the trained runs' task: its 250-step limit ends an episode in each of the 16 environments
# within 4,096 steps, whatever the CPU (on StarMazeArm only a lucky walk reaches the box)
TASK = "FourColoredRooms"


def test_runs_share_no_environment_seed_and_resumed_sessions_draw_new_ones():
    seeds = {s: env_seeds(s, 16) for s in range(20)}
    pooled = [x for s in seeds.values() for x in s]
    assert len(set(pooled)) == len(pooled)  # runs 0..19, 16 environments each: all distinct
    assert env_seeds(0, 16) == seeds[0]  # fixed for a given run
    assert not set(env_seeds(0, 16, step=50_000)) & set(seeds[0])
    with pytest.raises(ValueError, match="seed >= 0"):
        env_seeds(-1, 16)


def test_each_environment_resets_with_its_own_seed_in_workers_too():
    first = []
    for vec_env in ("dummy", "workers"):
        env = make_env(ENV, 4, seed=0, vec_env=vec_env, workers=2)
        try:
            assert seed_envs(env, 3) == env_seeds(3, 4)
            first.append(env.reset())
        finally:
            env.close()
    dummy, workers = first
    np.testing.assert_array_equal(dummy, workers)  # the same seeds, wherever the env steps
    assert len({frame.tobytes() for frame in dummy}) == 4  # four different start states


def _run(hsfa_file, folder, seed=0, extra=()):
    return train.main(
        ["--env", TASKS[TASK].env_id, "--model", str(hsfa_file), "--precompute-features",
         "--steps", "4096", "--seed",
         str(seed), "--no-progress", "--run-dir", str(folder), *extra]
    )  # fmt: skip


@pytest.fixture(scope="module")
def trained(hsfa_file, tmp_path_factory):
    """A 4,096-step run of seed 0."""
    return _run(hsfa_file, tmp_path_factory.mktemp("runs") / "r0")


def test_a_seed_replays_its_curve_and_weights_and_curve_json_keeps_the_diagnostics(
    hsfa_file, trained, tmp_path
):
    runs = [trained, _run(hsfa_file, tmp_path / "r1")]
    curves = [json.loads(run.curve.read_text()) for run in runs]
    assert curves[0]["values"]  # episodes ended: a curve to compare
    assert curves[0]["steps"] == curves[1]["steps"] and curves[0]["values"] == curves[1]["values"]
    assert curves[0]["diagnostics"] == curves[1]["diagnostics"]
    weights = [PPO.load(run.checkpoint, device="cpu").policy.state_dict() for run in runs]
    for key, tensor in weights[0].items():
        torch.testing.assert_close(tensor, weights[1][key], rtol=0, atol=0, msg=key)

    diagnostics = curves[0]["diagnostics"]
    assert set(DIAGNOSTIC_TAGS) <= set(diagnostics)
    shares = [diagnostics[f"diagnostics/action_{i}"]["values"] for i in range(3)]
    np.testing.assert_allclose(np.sum(shares, axis=0), 1.0, atol=1e-5)
    clip_share = diagnostics["diagnostics/clip_share"]["values"]
    assert all(0.0 <= v <= 1.0 for v in clip_share)
    entropy = diagnostics["train/entropy_loss"]["values"]
    assert all(-np.log(3) - 1e-4 <= v < 0 for v in entropy)  # -entropy of 3 actions

    # another seed: other diagnostics from the first updates on (4 updates suffice)
    other = json.loads(_run(hsfa_file, tmp_path / "other", 1, ["--steps", "512"]).curve.read_text())
    first = {tag: d["values"][:4] for tag, d in curves[0]["diagnostics"].items()}
    assert len(other["diagnostics"]["diagnostics/action_0"]["values"]) == 4
    assert {tag: d["values"] for tag, d in other["diagnostics"].items()} != first
    for i in range(3):
        assert (
            other["diagnostics"][f"diagnostics/action_{i}"]["values"]
            != first[f"diagnostics/action_{i}"]
        )


def test_feature_scale_ent_coef_and_advantage_norm_are_recorded_and_kept_on_resume(
    hsfa_file, tmp_path, capsys
):
    flags = ["--feature-scale", "0.25", "--ent-coef", "0.02", "--advantage-norm"]
    run = train.main(
        ["--model", str(hsfa_file), "--precompute-features", "--steps", "256", "--no-progress",
         "--run-dir", str(tmp_path / "r"), *flags]
    )  # fmt: skip
    settings = run.read_settings()
    assert settings["feature_scale"] == 0.25
    assert (settings["ppo"]["ent_coef"], settings["ppo"]["normalize_advantage"]) == (0.02, True)
    agent = PPO.load(run.final, device="cpu")  # the pixel agent scales as training did
    assert agent.policy.features_extractor.scale == 0.25
    assert (agent.ent_coef, agent.normalize_advantage) == (0.02, True)
    with pytest.raises(SystemExit):
        train.main(["--model", str(hsfa_file), "--precompute-features", "--steps", "512",
                    "--no-progress", "--run-dir", str(run.root), "--resume"])  # fmt: skip
    assert "feature_scale=0.25, not 1.0" in capsys.readouterr().err


def test_paper_exact_alone_normalises_advantages_by_default_and_a_resume_keeps_its_own(
    hsfa_file, tmp_path, capsys
):
    def train_(folder, *flags):
        return train.main(
            ["--model", str(hsfa_file), "--precompute-features", "--steps", "256",
             "--no-progress", "--run-dir", str(tmp_path / folder), *flags]
        )  # fmt: skip

    default, paper = train_("default"), train_("paper", "--paper-exact")
    ppo = default.read_settings()["ppo"]
    assert (ppo["normalize_advantage"], ppo["ent_coef"]) == (False, 0.003)
    ppo = paper.read_settings()["ppo"]
    assert (ppo["normalize_advantage"], ppo["ent_coef"]) == (True, 0.01)  # the paper's
    assert variant_label(default.read_settings()) == variant_label(paper.read_settings()) == ""
    # a run that normalised (as every run from before the default changed): resumed without
    # the flag, it still does
    normed = train_("normed", "--advantage-norm", "--ent-coef", "0.01")
    assert variant_label(normed.read_settings()) == "entropy 0.01, advantage norm"
    resumed = train_("normed", "--steps", "512", "--resume")
    ppo = resumed.read_settings()["ppo"]
    assert (ppo["normalize_advantage"], ppo["ent_coef"]) == (True, 0.01)
    with pytest.raises(SystemExit):  # but not told otherwise
        train_("normed", "--steps", "768", "--resume", "--no-advantage-norm")
    assert "normalize_advantage=True, not False" in capsys.readouterr().err
    assert PPO.load(resumed.checkpoint, device="cpu").normalize_advantage is True


def test_diagnose_gives_the_verdict_curves_behaviour_and_saturation(trained, tmp_path, capsys):
    data, _ = collect("MiniWorld-StarMaze-v0", 200, seed=0, progress=False)
    write_dataset(tmp_path / "walk.npz", data)
    plot = tmp_path / "diagnosis.png"
    report = diagnose.main(
        [str(trained.root), "--episodes", "1", "--data", str(tmp_path / "walk.npz"),
         "--plot", str(plot)]
    )  # fmt: skip
    out = capsys.readouterr().out
    final = trained.read_curve()["values"][-1]
    assert report["verdict"] == TASKS[TASK].verdict(final, 4096, 16) != "too short"
    assert f"final training mean episode length {final:,.1f}: {report['verdict']}" in out
    assert "policy entropy" in out and "features at the clip bound" in out
    # advice on learning for a run that did not learn
    assert ("docs/reliability.md" in out) == (report["verdict"] != "learned")
    assert sum(report["agent"]["actions"].values()) == pytest.approx(1.0, abs=1e-3)
    assert 0 <= report["features"]["agent_frames"] <= 1 and "fit_data" in report["features"]
    assert plot.stat().st_size > 10_000
    with pytest.raises(SystemExit):
        diagnose.main([str(trained.root), "--data", str(tmp_path / "missing.npz")])
    assert "no such file" in capsys.readouterr().err
    (tmp_path / "afile").write_text("")
    with pytest.raises(SystemExit):  # a plot under a file: refused before anything is played
        diagnose.main([str(trained.root), "--episodes", "0", "--plot", f"{tmp_path}/afile/x.png"])
    assert "afile is a file, not a folder" in capsys.readouterr().err


@pytest.mark.parametrize("values", [[61.0], []])
def test_diagnose_calls_a_run_too_short_to_tell_and_gives_no_advice(values, tmp_path, capsys):
    # 4,096 steps in 16 environments: none reached StarMazeArm's 1,500-step limit, so the mean
    # is of the episodes that happened to end early (or of none)
    run = RunFiles(tmp_path / "run")
    run.root.mkdir()
    run.write_settings(
        {"env": "MiniWorld-StarMazeArm-v0", "extractor": "hsfa", "seed": 0, "n_envs": 16}
    )
    run.curve.write_text(json.dumps({"trained_steps": 4096, "steps": [4096][: len(values)],
                                     "values": values}))  # fmt: skip
    report = diagnose.main([str(run.root), "--episodes", "0", "--no-plot"])
    out = capsys.readouterr().out
    assert report["verdict"] == "too short"
    assert TASKS["StarMazeArm"].verdict(61.0, 4096, 1) == "learned"  # n_envs counts
    assert ("no training episode ended in its 4,096 steps" in out) == (not values)
    assert "docs/reliability.md" not in out  # too short to tell: no advice on learning


@pytest.mark.parametrize(
    ("final", "verdict"), [(57.0, "LEARNED"), (400.0, "PARTLY"), (1500.0, "COLLAPSED")]
)
def test_evaluate_ends_with_whether_the_run_learned(tmp_path, final, verdict):
    run = RunFiles(tmp_path / "run")
    run.root.mkdir()
    run.curve.write_text(json.dumps({"steps": [128, 256], "values": [1500.0, final]}))
    assert run_verdict(run, "MiniWorld-StarMazeArm-v0", 61.0).startswith(
        f"UNFINISHED: {run.root} stopped at step 256"
    )  # its checkpoint: no model.zip yet
    run.final.write_bytes(b"")
    assert run_verdict(run, "MiniWorld-StarMazeArm-v0", 61.0).startswith(
        "TOO SHORT TO TELL: 256 steps in 1 environment(s), fewer than one episode's limit (1,500)"
    )  # the mean of the episodes that ended early
    run.curve.write_text(json.dumps({"steps": [128, 1536], "values": [1500.0, final]}))
    line = run_verdict(run, "MiniWorld-StarMazeArm-v0", 61.0)
    assert line.startswith(f"{verdict}: final training mean {final:.1f}")
    assert "the paper's hSFA: 69 (52 to 82)" in line  # no run.json: hSFA's cell
    assert ("experiments.diagnose" in line) == (verdict != "LEARNED")
    run.write_settings({"env": "MiniWorld-StarMazeArm-v0", "extractor": "pca", "n_envs": 1})
    assert "the paper's PCA: 773 (621 to 1069)" in run_verdict(
        run, "MiniWorld-StarMazeArm-v0", 61.0
    )
    assert run_verdict(run, "MiniWorld-StarMaze-v0", 61.0) == ""  # not a task of the table


@pytest.mark.parametrize(("scale", "floor"), [(1e-3, 0.05), (1.0, 0.05)])
def test_floored_advantages_scale_noise_by_the_floor_and_signal_to_unit_std(scale, floor):
    from gymnasium import spaces

    buffer = FlooredAdvantageBuffer(
        64, spaces.Box(-1, 1, (3,)), spaces.Discrete(3), n_envs=2, advantage_floor=floor
    )
    rng = np.random.default_rng(0)
    for _ in range(64):
        buffer.add(
            rng.normal(size=(2, 3)).astype(np.float32), np.zeros((2, 1)),
            scale * rng.normal(size=2), np.zeros(2, dtype=bool),
            torch.zeros(2), torch.zeros(2),
        )  # fmt: skip
    buffer.compute_returns_and_advantage(torch.zeros(2), np.zeros(2, dtype=bool))
    raw = buffer.returns - buffer.values  # the returns are the raw advantages' targets
    assert buffer.raw_advantage_std == pytest.approx(raw.std())
    expected = (raw - raw.mean()) / max(raw.std(), floor)
    np.testing.assert_allclose(buffer.advantages, expected, rtol=1e-5)
    assert (buffer.advantages.std() < 0.1) == (raw.std() < floor)
    with pytest.raises(ValueError, match="positive"):
        FlooredAdvantageBuffer(8, spaces.Box(-1, 1, (3,)), spaces.Discrete(3), advantage_floor=0)


def test_advantage_floor_is_recorded_restored_on_resume_and_exclusive(hsfa_file, tmp_path, capsys):
    args = ["--model", str(hsfa_file), "--precompute-features", "--no-progress",
            "--run-dir", str(tmp_path / "r"), "--advantage-floor", "0.05"]  # fmt: skip
    run = train.main([*args, "--steps", "256"])
    ppo = run.read_settings()["ppo"]
    assert (ppo["advantage_floor"], ppo["normalize_advantage"]) == (0.05, False)
    resumed = PPO.load(train.main([*args, "--steps", "512", "--resume"]).checkpoint)
    assert resumed.num_timesteps == 512 and resumed.rollout_buffer_class is FlooredAdvantageBuffer
    assert resumed.rollout_buffer_kwargs == {"advantage_floor": 0.05}
    assert "advantage floor 0.05" in variant_label(run.read_settings())
    with pytest.raises(SystemExit):
        train.main(
            [*args, "--steps", "256", "--no-advantage-norm", "--run-dir", str(tmp_path / "x")]
        )
    assert "--advantage-floor is a normalisation" in capsys.readouterr().err


def test_a_value_head_from_zero_stays_zero_while_no_reward_comes(hsfa_file, tmp_path):
    # the target-free maze never rewards: targets, values and advantages all stay 0
    run = train.main(
        ["--env", "MiniWorld-StarMaze-v0", "--model", str(hsfa_file), "--precompute-features",
         "--steps", "512", "--no-progress", "--run-dir", str(tmp_path / "r"), "--zero-value-head"]
    )  # fmt: skip
    assert run.read_settings()["value_init"] == "zero"
    policy = PPO.load(run.checkpoint, device="cpu").policy
    assert not policy.value_net.weight.any() and not policy.value_net.bias.any()
    advantage_std = run.read_curve()["diagnostics"]["diagnostics/advantage_std"]["values"]
    assert advantage_std and not any(advantage_std)


def test_resume_refuses_another_seed_or_model(hsfa_file, tmp_path, capsys):
    args = ["--model", str(hsfa_file), "--precompute-features", "--no-progress",
            "--run-dir", str(tmp_path / "r")]  # fmt: skip
    train.main([*args, "--steps", "128"])
    with pytest.raises(SystemExit):
        train.main([*args, "--steps", "256", "--resume", "--seed", "5"])
    assert "seed=0, not 5" in capsys.readouterr().err
    other = tmp_path / "other.pt"
    other.write_bytes(hsfa_file.read_bytes())
    with pytest.raises(SystemExit):
        train.main([*args[2:], "--model", str(other), "--steps", "256", "--resume"])
    assert f"was trained on --model {hsfa_file}, not {other}" in capsys.readouterr().err
    assert PPO.load(train.main([*args, "--steps", "256", "--resume"]).checkpoint).num_timesteps


def test_the_runs_table_gives_each_runs_verdict_and_rewarded_episodes(trained):
    runs, _ = find_runs(trained.root.parent)
    kept = trained.read_curve()["diagnostics"]["diagnostics/rewarded_episodes"]["values"]
    final = trained.read_curve()["values"][-1]
    row = next(line for line in report.runs_table(runs) if "| 0 | 4,096 |" in line)
    verdict = TASKS[TASK].verdict(final, 4096, 16)
    assert verdict in ("learned", "partly", "collapsed")  # 16 episodes' limits: long enough
    assert f"| {final:.1f} | {verdict} | – | {kept[-1]:,.0f} |" in row

"""experiments.report on fabricated TensorBoard logs whose table is known."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
from torch.utils.tensorboard import SummaryWriter

from experiments import report
from experiments.reporting import tables
from experiments.reporting.records import Evaluation, PolicyEpisodes
from experiments.runs.files import Run, RunFiles, claim_run, find_runs, variant_label

# final mean episode lengths per (env, extractor), one per seed, chosen to give known cells
FINALS = {
    ("StarMazeArm", "hsfa"): [52, 73, 82],  # 69 (52, 82)
    ("StarMazeArm", "naturecnn"): [270, 383, 592],  # 415 (270, 592)
    ("WallGap", "hsfa"): [184, 299, 300, 300, 300],  # 276.6 -> 277 (184, 300)
}


def _log(tb_dir: Path, steps: np.ndarray, values: np.ndarray, start: float = 1e9) -> None:
    """Log a curve as one training session would, a value every 10 s from ``start``."""
    writer = SummaryWriter(str(tb_dir))
    for i, (step, value) in enumerate(zip(steps, values, strict=True)):
        writer.add_scalar(report.TAG, float(value), int(step), walltime=start + 10 * i)
        writer.add_scalar("time/fps", 100.0, int(step), walltime=start + 10 * i)
    writer.close()


def _curve(final: float, steps: int = 2000) -> tuple[np.ndarray, np.ndarray]:
    x = np.arange(128, steps + 1, 128)
    return x, np.linspace(1000.0, final, len(x))


def _in_creation_order(tb_dir: Path) -> None:
    """Name the event files so that they sort as they were made: TensorBoard orders them by
    name, whose last part is a per-process writer count that is not zero-padded (writer 10
    sorts before writer 9 when both were made in the same second, as in a long test run)."""
    made = sorted(tb_dir.glob("events.out.tfevents.*"), key=lambda p: p.stat().st_mtime_ns)
    for i, path in enumerate(made):
        path.rename(tb_dir / f"events.out.tfevents.1000000000.fixture.{i:03d}")


@pytest.fixture()
def runs(tmp_path: Path) -> Path:
    root = tmp_path / "runs"
    for (env, extractor), finals in FINALS.items():
        for seed, final in enumerate(finals):
            # experiments.train's layout: <run>/tb/events..., named <Env>_<extractor>_s<seed>
            _log(root / f"{env}_{extractor}_s{seed}" / "tb", *_curve(final))
    # a run under another name, identified by its run.json, resumed into a second event file
    odd = root / "my-pca-run"
    odd.mkdir(parents=True)
    ppo = {"n_steps": 8, "normalize_advantage": False, "ent_coef": 0.003}
    default_rollout = {"n_envs": 16, "ppo": ppo}
    (odd / "run.json").write_text(
        json.dumps(
            {"env": "MiniWorld-FourColoredRooms-v0", "extractor": "pca", "seed": 7}
            | default_rollout
        )
    )
    # (stopped after step 512, resumed from a checkpoint at 256: its steps from 384 on purged)
    _log(odd / "tb", np.array([128, 256, 384, 512]), np.array([250.0, 240.0, 500.0, 510.0]))
    SummaryWriter(str(odd / "tb"), purge_step=384).close()
    _log(odd / "tb", np.array([384, 512, 640]), np.array([235.0, 230.0, 222.0]), start=2e9)
    _in_creation_order(odd / "tb")
    # a run with the paper's literal rollout is a row of its own
    exact = root / "StarMazeArm_hsfa_s9"
    settings = {"env": "MiniWorld-StarMazeArm-v0", "extractor": "hsfa", "seed": 9}
    (exact / "tb").mkdir(parents=True)
    (exact / "run.json").write_text(json.dumps(settings | {"n_envs": 1, "ppo": {"n_steps": 128}}))
    _log(exact / "tb", *_curve(80.0))
    # evaluated before episodes were seeded by their index: said in its row
    (exact / "evaluation.json").write_text(json.dumps({"episodes": 100, "agent": {"mean": 61.5}}))
    seeded = {"episodes": 30, "agent": {"mean": 250.5}, "scheme": "seeded-episodes"}
    seeded |= {"agent_file": "checkpoint.zip", "agent_steps": 640}  # evaluated in training
    (odd / "evaluation.json").write_text(json.dumps(seeded))
    # event files that cannot be attributed to a run, and a run that logged nothing yet
    _log(root / "scratch", np.array([1]), np.array([1.0]))
    SummaryWriter(str(root / "StarMazeArm_pca_s0" / "tb")).close()
    # another study's runs in a subfolder are not part of this one
    _log(root / "small" / "WallGap_pca_s0" / "tb", *_curve(10.0))
    return root


def test_report_reproduces_a_known_table(runs: Path, tmp_path: Path):
    out = tmp_path / "docs" / "results.md"
    text = report.main([str(runs), "--out", str(out)])
    assert out.read_text() == text
    paper = [f"{t}, paper" for t in ("StarMazeArm", "WallGap", "FourColoredRooms")]
    expected = [  # each task with runs, the paper's cell beside ours
        f"| agent | StarMazeArm | {paper[0]} | WallGap | {paper[1]} | FourColoredRooms | "
        f"{paper[2]} |",
        "| hSFA | **69** (52, 82); median 73; IQM 69 [52, 82]; 3 of 3 learned | 69 (52, 82) | "
        "**277** (184, 300); median 300; IQM 300 [223, 300]; 1 of 5 learned | 277 (184, 300) | "
        "– | 232 (225, 239) |",
        "| hSFA, paper-exact | 80 (1 seed) | – | – | – | – | – |",
        "| NatureCNN | 415 (270, 592); median 383; IQM 415 [270, 592]; 0 of 3 learned | "
        "415 (270, 592) | – | "
        "266 (233, 300) | – | 187 (178, 201) |",
        "| PCA | – | 773 (621, 1069) | – | 179 (168, 191) | 222 (1 seed, too short to tell) | "
        "222 (212, 233) |",  # 640 steps: too short to tell, never bold
        "| Random (paper) | – | 1134 (53, 1500) | – | 300 (300, 300) | – | 231 (9, 250) |",
        "| Optimal (paper) | – | 36 | – | 76 | – | 53 |",
    ]
    table = report.results_table(find_runs(runs)[0])
    assert [table[0], *table[2:]] == expected
    for line in expected:
        assert line in text
    # the run listing names the resumed run with its last step and its training time: the
    # 10 s its first session logged before the purged steps and the second's 20 s, not the
    # pause between them
    odd = "| FourColoredRooms | PCA | 16x8 | 7 | 640 | 30 s | 222.0 | too short | "
    odd += "250.5 (30, checkpoint at step 640) |"
    assert odd in text
    exact = (
        "| StarMazeArm | hSFA | paper-exact | 9 | 1,920 | 2 min | 80.0 | learned | "
        "61.5 (100, one environment) |"
    )
    assert exact in text
    assert "Training time of these 13 runs: 28 min summed" in text
    assert "no rollout/ep_len_mean logged yet" in text and "scratch" in text
    for env in ("StarMazeArm", "WallGap", "FourColoredRooms"):
        image = out.parent / "img" / f"curves_{env}.png"
        assert image.stat().st_size > 1000
        assert f"](img/curves_{env}.png)" in text
    assert not (out.parent / "img" / "curves_StarMazeRandom.png").exists()
    assert "small" not in text
    assert "Cells: 1 seed x 640 steps; 1 to 5 seeds x 1,920 steps;" in text
    # the statistics over seeds: hSFA against each agent it shares a task with, the figure, CSV
    assert "#### Statistics over seeds" in text
    assert "| P(hSFA's run ends shorter) | StarMazeArm | WallGap | all tasks both ran |" in text
    assert "| hSFA vs NatureCNN | 1.00 [" in text  # each hSFA seed ended shorter than each CNN
    assert (out.parent / "img" / "aggregate.png").stat().st_size > 1000
    rows = (out.parent / "results-table.csv").read_text().splitlines()
    assert rows[0] == "task,agent,seed,steps,final_length,normalised_score" and len(rows) == 14


def test_report_states_the_study_it_belongs_to(runs: Path, tmp_path: Path):
    record = {
        "scale": "medium",
        "reduced": "300,000 PPO steps",
        "sessions": [{"cpus": 2, "wall_s": 3600.0}, {"cpus": 2, "wall_s": 5400.0}],
        "steps": {"a": {"status": "ok"}, "b": {"status": "failed"}},
    }
    (runs / "study-medium.json").write_text(json.dumps(record))
    online = {**record, "scale": "online", "sessions": record["sessions"][:1]}
    (runs / "study-online.json").write_text(json.dumps(online))  # a second scale's runs here
    text = report.main([str(runs), "--out", str(tmp_path / "r.md")])
    assert "`python -m experiments.reproduce --scale medium`: 1 steps finished" in text
    assert "in 2.5 h of wall time over 2 sessions with 2 Ray CPUs" in text
    assert "Reduced from the paper's study: 300,000 PPO steps." in text
    assert "--scale online`" not in text  # its table is a section of its own
    args = [str(runs), "--out", str(tmp_path / "online.md"), "--section", "online"]
    text = report.main(args)
    assert "--scale online`: 1 steps finished, in 60 min of wall time over 1 session" in text
    assert "--scale medium`" not in text
    (runs / "study-medium.json").write_text("{")
    assert "unreadable" in report.main([str(runs), "--out", str(tmp_path / "r.md")])


def test_tasks_and_seeds_pick_a_smaller_study_out_of_a_shared_folder(runs: Path, tmp_path, capsys):
    args = [str(runs), "--out", str(tmp_path / "r.md"), "--tasks", "StarMazeArm"]
    table = report.main([*args, "--seeds", "0,1"]).split("#### Runs")[0]
    # seeds 0 and 1 of 52, 73, 82
    assert (
        "| hSFA | **62** (52, 73); median 62; IQM 62 [52, 73]; 2 of 2 learned | 69 (52, 82) |"
        in table
    )
    assert "WallGap" not in table.split("| agent |")[1].splitlines()[0]
    with pytest.raises(SystemExit):
        report.main([*args, "--tasks", "StarMazeArms"])
    with pytest.raises(SystemExit):  # a run that logged nothing yet does not hide the cause
        report.main([*args, "--seeds", "55"])
    err = capsys.readouterr().err
    assert "logged runs matches --tasks / --seeds" in err and "logged nothing yet" in err


def test_seeds_that_are_not_integers_are_a_usage_error_showing_the_form(tmp_path, capsys):
    with pytest.raises(SystemExit):
        report.main([str(tmp_path), "--seeds", "0,x"])
    assert "'0,x' is not a comma-separated list of seeds; write e.g. --seeds 0,1,2" in (
        capsys.readouterr().err
    )


def test_seeds_note_takes_step_counts_a_few_steps_apart_as_one():
    def run(extractor: str, seed: int, steps: int) -> Run:
        return Run("StarMazeArm", extractor, seed, Path(f"{extractor}{seed}"), np.array([steps]),
                   np.array([50.0]))  # fmt: skip

    runs = [run("hsfa", 0, 300_032), run("hsfa", 1, 300_064), run("naturecnn", 0, 300_032),
            run("pca", 0, 150_016)]  # fmt: skip
    assert report.seeds_note(runs) == (
        "1 seed x 150,016 steps; 1 to 2 seeds x 300,032 to 300,064 steps"
    )


def test_report_replaces_only_its_section(runs: Path, tmp_path: Path):
    out = tmp_path / "results.md"
    out.write_text(
        "# Results\n\nHand-written intro.\n\n<!-- paper-table:start -->\n<!-- paper-table:end -->"
        "\n\n<!-- results-table:start -->\nold table\n"
        "<!-- results-table:end -->\n\nHand-written notes.\n"
    )
    first = report.main([str(runs), "--out", str(out)])
    assert first.startswith("# Results\n\nHand-written intro.\n\n<!-- paper-table:start -->")
    assert "| PCA | 773 (621, 1069) | 1005 (911, 1099) |" in first  # the paper's whole table
    assert first.endswith("<!-- results-table:end -->\n\nHand-written notes.\n")
    assert "old table" not in first
    assert report.main([str(runs), "--out", str(out)]) == first  # idempotent
    # a second study's table goes into its own section; the first is kept
    both = report.main([str(runs), "--out", str(out), "--section", "schedule"])
    assert both.startswith(first.removesuffix("\n")) and "<!-- schedule:start -->" in both
    # the paper's whole table once per file, not under each study's table
    assert both.count("The paper's table (Lange et al.") == 1
    alone = tmp_path / "alone.md"
    report.main([str(runs), "--out", str(alone)])
    assert alone.read_text().count("<!-- paper-table:start -->") == 1  # appended when missing
    assert (out.parent / "img" / "schedule_curves_StarMazeArm.png").is_file()


def test_replace_section_appends_and_rejects_broken_markers():
    assert report.replace_section("", "x", "body") == "<!-- x:start -->\nbody\n<!-- x:end -->\n"
    assert report.replace_section("# T\n", "x", "b").startswith("# T\n\n<!-- x:start -->\nb\n")
    with pytest.raises(ValueError, match="markers"):
        report.replace_section("<!-- x:end -->\n<!-- x:start -->\n", "x", "b")
    with pytest.raises(ValueError, match="markers"):
        report.replace_section("<!-- x:start -->\n", "x", "b")


def test_seed_band_counts_only_the_seeds_that_reached_a_step():
    long = Run("E", "hsfa", 0, Path("a"), np.array([0, 1000]), np.array([100.0, 0.0]))
    short = Run("E", "hsfa", 1, Path("b"), np.array([0, 500]), np.array([300.0, 300.0]))
    steps, mean, low, high = report.seed_band([long, short], points=11)
    np.testing.assert_allclose(steps, np.linspace(0, 1000, 11))
    np.testing.assert_allclose(mean[0], 200.0)
    np.testing.assert_allclose([low[5], high[5]], [50.0, 300.0])
    np.testing.assert_allclose([mean[-1], low[-1], high[-1]], [0.0, 0.0, 0.0])


def test_missing_runs_folder_is_a_clear_error(tmp_path: Path, capsys):
    with pytest.raises(SystemExit):
        report.main([str(tmp_path / "nope"), "--out", str(tmp_path / "r.md")])
    assert "no run folder" in capsys.readouterr().err


def test_representations_section_from_analysis_summaries(runs: Path, tmp_path: Path):
    analyses = tmp_path / "reports"
    for layout, extractor, error in [
        ("starmaze", "naturecnn", 60.0),
        ("starmaze", "pca", 34.0),
        ("starmaze", "hsfa", 31.0),
    ]:
        folder = analyses / f"{layout}_{extractor}"
        folder.mkdir(parents=True)
        (folder / "feature_maps.png").write_bytes(b"\x89PNG fake")
        summary = {
            "extractor": extractor,
            "layout": layout,
            "frames": 40000,
            "heading": {"mean_error_deg": error, "median_error_deg": error / 2},
            "position": {
                "r2_linear": 0.5,
                "r2_knn": 0.9,
                "mean_error_linear": 2.0,
                "mean_error_knn": 0.8,
                "mean_error_constant": 4.0,
            },
            "figures": {"feature_maps": "feature_maps.png"},
            "model": f"models/{layout}_{extractor}.pt",
            "data": f"data/{layout}_test.npz",
        }
        if extractor == "naturecnn":
            summary["agent_steps"] = 100096
        if extractor == "pca":  # a summary with the room read-out
            room = {"balanced_accuracy_linear": 0.7, "balanced_accuracy_knn": 0.95}
            summary["room"] = room | {"chance": 1 / 6, "rooms": [*range(6)], "frames": [10] * 6}
            box = {"task": "MiniWorld-StarMazeArm-v0", "views": 200, "change": 4.5}
            summary["box"] = box | {"test_distance": 10.0, "ratio": 0.45}
        if extractor == "hsfa":  # analysed with --per-layer, fine-tuned
            summary["whitened_slowness"] = 0.25
            summary["finetuned"] = "fine-tuned 100 steps"
            summary["heading_by_layer"] = [
                {"layer": i + 1, "n_values": n, "mean_error_deg": e, "median_error_deg": e / 2}
                for i, (n, e) in enumerate([(5280, 35.0), (800, 28.0), (32, error)])
            ]
        (folder / "summary.json").write_text(json.dumps(summary))
    out = tmp_path / "docs" / "results.md"
    text = report.main([str(runs), "--out", str(out), "--analyses", str(analyses)])
    rows = [line for line in text.splitlines() if line.startswith("| StarMaze |")]
    rows = [line for line in rows if "| 40,000 |" in line]  # the per-layer table aside
    assert rows == [
        "| StarMaze | hSFA (fine-tuned) | 40,000 | 31.0 | 15.5 | – | 0.500 | 0.900 | 2.00 | 0.80 "
        "| 4.00 | – | – | 0.2500 |",
        "| StarMaze | PCA | 40,000 | 34.0 | 17.0 | – | 0.500 | 0.900 | 2.00 | 0.80 | 4.00 "
        "| 0.70 / 0.95 (0.17) | 0.45 | – |",
        "| StarMaze | NatureCNN (agent of 100,096 steps) | 40,000 | 60.0 | 30.0 | – | 0.500 "
        "| 0.900 | 2.00 | 0.80 | 4.00 | – | – | – |",
    ]
    assert (out.parent / "img" / "starmaze_hsfa_feature_maps.png").read_bytes() == b"\x89PNG fake"
    assert "](img/starmaze_hsfa_feature_maps.png)" in text
    assert (
        "python -m experiments.analyze --extractor hsfa --model models/starmaze_hsfa.pt "
        f"--data data/starmaze_test.npz --out {analyses / 'starmaze_hsfa'} --per-layer"
    ) in text
    assert "--out " + str(analyses / "starmaze_pca") + "\n" in text  # no --per-layer for PCA
    assert "| layout | features | layer 1 | layer 2 | layer 3 |" in text
    by_layer = (
        "| StarMaze | hSFA (fine-tuned) | 35.0 / 17.5 (5,280) | 28.0 / 14.0 (800) "
        "| 31.0 / 15.5 (32) |"
    )
    assert by_layer in text
    assert text.index("<!-- results-table:end -->") < text.index("<!-- representations:start -->")
    # a second set of analyses keeps its own section beside the first
    again = report.main(
        ["--out", str(out), "--analyses", str(analyses), "--analyses-section", "online-features"]
    )
    assert "<!-- online-features:start -->" in again and "<!-- representations:start -->" in again


def test_several_run_folders_make_one_table(runs: Path, tmp_path: Path):
    out = tmp_path / "results.md"
    text = report.main([str(runs), str(runs / "small"), "--out", str(out)])
    pca = "| PCA | – | 773 (621, 1069) | **10** (1 seed) | 179 (168, 191) | 222 (1 seed, too short"
    assert pca in text  # the subfolder's WallGap run beside the others
    hsfa = (
        "| hSFA | **69** (52, 82); median 73; IQM 69 [52, 82]; 3 of 3 learned | 69 (52, 82) | "
        "277 (184, 300); median 300; IQM 300 [223, 300]; 1 of 5 learned | 277 (184, 300) | – |"
    )
    assert hsfa in text


def test_runs_short_of_the_study_length_are_listed_not_averaged(runs: Path, tmp_path, capsys):
    text = report.main([str(runs), "--out", str(tmp_path / "r.md"), "--min-steps", "1000"])
    assert "my-pca-run: at step 640 of 1,000" in text
    assert "| FourColoredRooms | PCA | 16x8 | 7 |" not in text
    for flag in ("--min-steps", "--at-steps"):  # no run is that long: the flag is named
        with pytest.raises(SystemExit):
            report.main([str(runs), "--out", str(tmp_path / "r.md"), flag, "100000"])
        err = capsys.readouterr().err
        assert f"no run reaches {flag} 100,000 (the longest has 1,920 steps): lower {flag}" in err


def test_a_run_kept_as_its_records_is_read_like_its_logs(runs: Path, tmp_path: Path):
    logged = {r.path.name: r for r in find_runs(runs)[0]}["StarMazeArm_hsfa_s9"]
    kept = tmp_path / "kept" / "StarMazeArm_hsfa_s9"
    kept.mkdir(parents=True)
    for name in ("run.json", "evaluation.json"):
        (kept / name).write_bytes((logged.path / name).read_bytes())
    RunFiles(logged.path).write_curve(trained_steps=1920)
    (kept / "curve.json").write_bytes((logged.path / "curve.json").read_bytes())
    (run,), skipped = find_runs(kept.parent)
    assert not skipped and (run.env, run.extractor, run.seed, run.agent) == (
        "StarMazeArm", "hsfa", 9, "hsfa, paper-exact")  # fmt: skip
    np.testing.assert_array_equal(run.steps, logged.steps)
    np.testing.assert_allclose(run.values, logged.values, atol=1e-3)
    assert RunFiles(kept).trained_steps() == 1920
    text = report.main([str(kept.parent), "--out", str(tmp_path / "results.md")])
    # curve.json keeps the training time of the logs it was written from (14 x 10 s)
    exact = "| StarMazeArm | hSFA | paper-exact | 9 | 1,920 | 2 min | 80.0 | learned | 61.5 (100, "
    assert exact in text
    # a damaged record is named, not a traceback
    (kept / "curve.json").write_text('{"steps": [1, 2], "values": [3]}')
    runs_found, skipped = find_runs(kept.parent)
    assert not runs_found and "curve.json is unreadable (2 steps but 1 values)" in skipped[0]
    for points, says in (
        ('[1, 2], "values": [3, NaN]', "values[1] (at step 2) is nan"),
        ('[1, 2], "values": [3, "4"]', "values[1] = '4' is not a number"),
        ('[2, 1], "values": [3, 4]', "steps[1] = 1 is not a step count after 2"),
    ):
        (kept / "curve.json").write_text('{"steps": ' + points + "}")
        runs_found, skipped = find_runs(kept.parent)
        assert not runs_found and says in skipped[0]


def test_a_run_whose_logs_were_emptied_or_cut_is_read_from_its_curve(runs: Path, tmp_path):
    run = runs / "StarMazeArm_hsfa_s9"
    RunFiles(run).write_curve(trained_steps=1920)
    (event,) = (run / "tb").glob("events.out.*")
    intact = {r.path.name: r for r in find_runs(runs)[0]}["StarMazeArm_hsfa_s9"]
    for cut in (0, event.stat().st_size // 3):
        with open(event, "r+b") as f:
            f.truncate(cut)
        found, skipped = find_runs(runs)
        (again,) = [r for r in found if r.path == run]
        np.testing.assert_array_equal(again.steps, intact.steps)
        assert again.train_seconds == intact.train_seconds and not any("s9" in s for s in skipped)


def test_two_runs_of_one_seed_count_as_one_seed(runs: Path, tmp_path: Path):
    copy = tmp_path / "copy"
    shutil.copytree(runs / "StarMazeArm_hsfa_s9", copy / "StarMazeArm_hsfa_s9")
    text = report.main([str(runs), str(copy), "--out", str(tmp_path / "r.md")])
    assert "| hSFA, paper-exact | 80 (1 seed) |" in text
    assert f"{copy / 'StarMazeArm_hsfa_s9'}: StarMazeArm hSFA, paper-exact seed 9 again" in text


def test_a_run_in_training_is_marked_so(runs: Path, tmp_path: Path):
    row = "| StarMazeArm | hSFA | paper-exact | 9 | 1,920 | 2 min | 80.0 | "
    with claim_run(runs / "StarMazeArm_hsfa_s9"):  # as its training holds it
        text = report.main([str(runs), "--out", str(tmp_path / "r.md")])
        assert claim_run(runs / "StarMazeArm_hsfa_s9").holder()["pid"] == os.getpid()
    assert row + "in training |" in text
    assert claim_run(runs / "StarMazeArm_hsfa_s9").holder() is None
    assert row + "learned |" in report.main([str(runs), "--out", str(tmp_path / "r.md")])


def test_paper_rows_without_runs_say_not_run_here_beside_the_paper(runs: Path, tmp_path: Path):
    rows = ["hsfa", "naturecnn", "customcnn", "pca"]
    text = report.main([str(runs), "--out", str(tmp_path / "r.md"), "--paper-rows", ",".join(rows)])
    ours = next(line for line in text.splitlines() if line.startswith("| CustomCNN |"))
    assert ours == (
        "| CustomCNN | not run here | 652 (288, 1487) | not run here | 300 (299, 300) | "
        "not run here | 237 (211, 250) |"
    )
    names = [line.split(" | ")[0] for line in text.splitlines() if line.startswith("| ")]
    assert names.index("| NatureCNN") < names.index("| CustomCNN") < names.index("| PCA")


def test_agent_variants_get_rows_of_their_own(tmp_path: Path):
    ppo = {"n_steps": 8, "normalize_advantage": False, "ent_coef": 0.003}
    base = {"env": "MiniWorld-StarMazeArm-v0", "seed": 0, "n_envs": 16, "ppo": ppo}
    online = {"refit_at": [80000], "window": 80000, "align": True}
    variants = {
        "StarMazeArm_hsfa-online_s0": {"extractor": "hsfa-online", "online": online},
        "noalign": {"extractor": "hsfa-online", "online": {**online, "align": False}},
        "growing": {"extractor": "hsfa-online", "online": {**online, "refit_at": [10000, 40000]}},
        "warmup": {"extractor": "hsfa-online", "online": {**online, "refit_at": [20000]}},
        "slow": {"extractor": "naturecnn-slow", "slowness_coef": 0.1, "slowness_head": 32},
        # a run from before the default changed: its record has SB3's normalisation, or none
        "older": {"extractor": "naturecnn", "ppo": {"n_steps": 8}},
    }
    for i, (name, settings) in enumerate(variants.items()):
        run = tmp_path / name
        run.mkdir()
        (run / "run.json").write_text(json.dumps(base | settings))
        curve = {"trained_steps": 256, "steps": [128, 256], "values": [900.0, 100.0 + i]}
        (run / "curve.json").write_text(json.dumps(curve))
    table = report.results_table(find_runs(tmp_path)[0])
    rows = [line.split(" | ")[0].lstrip("| ") for line in table[2:]]
    assert rows[:6] == [
        "NatureCNN, entropy 0.01, advantage norm", "hSFA online", "hSFA online, fits at 10k/40k",
        "hSFA online, fits at 20k", "hSFA online, no alignment",
        "NatureCNN + slowness, slowness 0.1",
    ]  # fmt: skip
    text = report.main(
        [str(tmp_path), "--extractors", "naturecnn-slow", "--out", str(tmp_path / "r.md")]
    )
    assert "NatureCNN + slowness, slowness 0.1" in text and "hSFA online" not in text
    assert "NatureCNN, entropy 0.01" not in text
    (tmp_path / "warmup" / "curve.json").write_text("{}")  # another extractor's damage
    (tmp_path / "slow" / "curve.json").write_text("{}")
    runs_found, skipped = find_runs(tmp_path, extractors=["naturecnn-slow"])
    assert not runs_found and len(skipped) == 1 and str(tmp_path / "slow") in skipped[0]
    slow = {"extractor": "naturecnn-slow"}  # a run from before the head: the loss on the features
    assert variant_label(slow) == "loss on the 512 features"
    assert variant_label({**slow, "slowness_head": 8}) == "head of 8"
    with pytest.raises(SystemExit):
        report.main([str(tmp_path), "--extractors", "resnet", "--out", str(tmp_path / "r.md")])


def test_at_steps_compares_runs_at_one_budget(runs: Path, tmp_path: Path):
    text = report.main(
        [str(runs), "--out", str(tmp_path / "r.md"), "--at-steps", "1000", "--section", "early"]
    )
    # the curves fall linearly from 1000 to each final over 128..1920: at step 1024 (the
    # first logged at or after 1,000) hSFA seed 0 (final 52) is at 1000 - 948 * 7/14
    assert "| StarMazeArm | hSFA | ? | 0 | 1,024 | – | 526.0 | too short | – |" in text
    assert "### Mean episode length after 1,000 steps" in text
    assert "| StarMazeArm | hSFA | paper-exact | 9 | 1,024 |" in text and "61.5 (100)" not in text
    assert "runs/my-pca-run: at step 640 of 1,000" in text


def test_image_names_are_unique_per_analysis_folder(tmp_path: Path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    reports = Path("reports")
    assert report.image_name(reports / "starmaze_hsfa", reports) == "starmaze_hsfa_feature_maps.png"
    nested = reports / "finetune" / "starmaze_hsfa"
    assert report.image_name(nested, reports) == "finetune_starmaze_hsfa_feature_maps.png"
    assert report.image_name(nested, nested.parent) == "finetune_starmaze_hsfa_feature_maps.png"
    elsewhere = tmp_path / "other" / "starmaze_hsfa"
    assert report.image_name(elsewhere, elsewhere.parent) == "starmaze_hsfa_feature_maps.png"
    summary = {
        "extractor": "hsfa",
        "frames": 100,
        "heading": {"mean_error_deg": 30.0, "median_error_deg": 20.0},
        "position": dict.fromkeys(
            ["r2_linear", "r2_knn", "mean_error_linear", "mean_error_knn", "mean_error_constant"],
            0.5,
        ),
        "figures": {"feature_maps": "feature_maps.png"},
    }
    for folder, content in [(reports / "starmaze_hsfa", b"top"), (nested, b"finetuned")]:
        folder.mkdir(parents=True)
        (folder / "feature_maps.png").write_bytes(content)
        (folder / "summary.json").write_text(json.dumps(summary))
    img = tmp_path / "img"
    img.mkdir()
    report.read_analyses(reports, img)
    report.read_analyses(nested.parent, img)  # the same folder name, another analysis
    assert (img / "starmaze_hsfa_feature_maps.png").read_bytes() == b"top"
    assert (img / "finetune_starmaze_hsfa_feature_maps.png").read_bytes() == b"finetuned"


def test_the_finetune_table_from_hsfa_variants_rows(tmp_path: Path):
    def row(train: str, frames: int, before: float, after: float) -> dict:
        scores = [
            {"test_whitened_slowness": v, "heading_mean_error_deg": 20.0} for v in (before, after)
        ]
        return {"train": train, "test": "t.npz", "frames": frames, "finetune": True,
                "closed_form": scores[0], "finetuned": scores[1], "finetune_seconds": 61.2,
                "finetune_result": {"steps": 300, "stopped": "patience"},
                "machine": "Intel Xeon", "threads": 1}  # fmt: skip

    results = tmp_path / "wallgap.json"
    rows = [row("data/wallgap_train.npz", 10000, 0.5, 0.4), {"frames": 5, "finetune": False}]
    results.write_text(json.dumps(rows))
    other = tmp_path / "starmaze.json"
    other.write_text(json.dumps([row("data/starmaze_train.npz", 5000, 0.2, 0.25)]))
    out = tmp_path / "analysis.md"
    text = report.main(["--variants", str(results), str(other), "--out", str(out)])
    table = [line for line in text.splitlines() if line.startswith(("| StarMaze", "| WallGap"))]
    assert table[0].startswith("| StarMaze | 5,000 | 0.2000 | 0.2500 | +25.0% | 20.0 | 20.0 |")
    assert table[1].startswith("| WallGap | 10,000 | 0.5000 | 0.4000 | -20.0% |")
    assert "300 steps, 61 s (patience)" in table[1] and "Intel Xeon, 1 torch thread(s)" in text
    assert "<!-- finetune-sizes:start -->" in out.read_text()
    results.write_text(json.dumps([{"frames": 5}]))
    with pytest.raises(SystemExit):
        report.main(["--variants", str(results), "--out", str(out)])


def _summary(layout: str, extractor: str, error: float, r2: float, **more) -> dict:
    position = {"r2_linear": r2, "r2_knn": 0.9, "mean_error_linear": 2.0}
    position |= {"mean_error_knn": 0.8, "mean_error_constant": 4.0}
    heading = {"mean_error_deg": error, "median_error_deg": error / 2}
    return (
        {"extractor": extractor, "layout": layout, "frames": 100}
        | {
            "heading": heading,
            "position": position,
        }
        | more
    )


def test_readouts_and_failed_episodes_go_beside_the_table(
    runs: Path, tmp_path, monkeypatch, capsys
):
    monkeypatch.chdir(tmp_path)  # the project's root: docs/analysis.md beside docs/results.md
    analyses = tmp_path / "reports"
    room = {"balanced_accuracy_linear": 0.614, "balanced_accuracy_knn": 0.9, "chance": 1 / 3}
    room |= {"rooms": [0, 2], "frames": [76608, 990], "recall_linear": [1, 0.11]}
    box = {"task": "MiniWorld-WallGap-v0", "views": 200, "change": 17.5, "test_distance": 7.35}
    box["ratio"] = 2.381
    for name, summary in {
        "starmaze_hsfa": _summary("starmaze", "hsfa", 31.0, 0.35),
        "starmaze_pca": _summary("starmaze", "pca", 38.0, -0.01),
        "wallgap_hsfa": _summary("wallgap", "hsfa", 25.2, 0.387, room=room, box=box),
        "wallgap_a_tuned": _summary("wallgap", "hsfa", 1.0, 1.0, finetuned="100 steps", frames=200),
        "wallgap_b_fewer": _summary("wallgap", "hsfa", 2.0, 1.0, frames=50),
        "wallgap_naturecnn": _summary("wallgap", "naturecnn", 76.0, 0.0, agent_steps=100),
    }.items():
        (analyses / name).mkdir(parents=True)
        (analyses / name / "summary.json").write_text(json.dumps(summary))
    # WallGap's limit is 300 steps: seed 0 has 3 episodes at it (2 where they began, 1 of
    # them with the box there too, 1 that saw the box), seed 1 one (where it began, the box
    # elsewhere, unseen); seed 2 records no end rooms, seed 3 lists that disagree: neither is
    # counted
    for seed, lengths, same, home, seen in [
        (0, [300, 120, 300, 300], [1, 0, 1, 0], [0, 0, 1, 0], [1, 1, 0, 0]),
        (1, [300, 80], [1, 1], [0, 0], [0, 1]),
        (2, [300], None, None, None),
        (3, [300, 300], [1], None, None),
    ]:
        agent = {"mean": float(np.mean(lengths)), "lengths": lengths}
        agent["ended_in_start_room"] = None if same is None else [bool(s) for s in same]
        agent["box_in_start_room"] = None if home is None else [bool(h) for h in home]
        agent["box_seen"] = None if seen is None else [bool(h) for h in seen]
        record = {"episodes": 100, "agent": agent}  # counted: the episodes recorded
        if seed < 2:  # the random policy's episodes of the same seeds: the same in each
            random = {"mean": 227.5, "lengths": [300, 300, 10, 300]}
            random |= {"ended_in_start_room": [1, 1, 0, 0], "box_in_start_room": [0] * 4}
            random |= {"box_seen": [1, 0, 1, 1]}
            record["random"] = random
        (runs / f"WallGap_hsfa_s{seed}" / "evaluation.json").write_text(json.dumps(record))
    out = tmp_path / "docs" / "results.md"
    text = report.main([str(runs), "--out", str(out), "--readouts", str(analyses)])
    lines = text.splitlines()
    header = lines.index(
        "| task | layout | hSFA heading error (deg) | PCA heading error (deg) | hSFA position "
        "R² | PCA position R² | hSFA room read-out | PCA room read-out | hSFA box in view "
        "| PCA box in view | test frames by room |"
    )
    assert lines[header + 2 : header + 6] == [  # an agent's or a fine-tuned model's: not shown
        "| StarMazeArm | StarMaze | 31.0 | 38.0 | 0.350 | -0.010 | – | – | – | – | – |",
        "| WallGap | WallGap | 25.2 | – | 0.387 | – | 0.61 (0.33): 1.00 / 0.11 | – | 2.38 "
        "| – | 0: 76,608 / 2: 990 |",
        "| FourColoredRooms | FourColoredRooms | – | – | – | – | – | – | – | – | – |",
        "",
    ]
    assert "[analysis.md](analysis.md#what-the-features-encode-on-each-layout)" in text
    elsewhere = report.main([str(runs), "--out", "reports/r.md", "--readouts", str(analyses)])
    assert "[analysis.md](../docs/analysis.md#what-the-features-encode-on-each-layout)" in elsewhere
    hsfa = (
        "| WallGap | hSFA | 2 | 6 | 4 | 1 (25%) | 1 (25%) | 3 (75%) | 2 (50%) | s0: 2 of 3, "
        "s1: 1 of 1 |"
    )
    random = "| WallGap | Random | – | 4 | 3 | 0 (0%) | 2 (67%) | 2 (67%) | 2 (67%) | – |"
    assert lines.index(random) == lines.index(hsfa) + 1  # after the task's agents
    assert text.count(random) == 1  # once, though two evaluations played it
    assert "<!-- representations:start -->" not in text  # --readouts writes no such section
    assert text.index("#### What the features encode") < text.index("#### Statistics over seeds")
    at = report.main([str(runs), "--out", str(out), "--at-steps", "1000"])
    assert "#### Where the failed" not in at  # cut-short runs: their evaluations are of others
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(SystemExit):
        report.main([str(runs), "--out", str(out), "--readouts", str(empty)])
    assert f"--readouts {empty}: no experiments.analyze summary.json" in capsys.readouterr().err


def test_failed_episodes_count_the_box_only_where_every_seed_records_it():
    boxed = PolicyEpisodes(
        mean=250.0,
        lengths=[250, 9, 250],
        ended_in_start_room=[1, 1, 1],
        box_in_start_room=[0, 1, 1],
        box_seen=[0, 1, 1],  # in the last episode, which did not find it
    )
    unknown = PolicyEpisodes(mean=250.0, lengths=[250, 250], ended_in_start_room=[0, 1])
    assert boxed.at_limit(250) == (3, 2, 2, 1, 1, 1)  # the box elsewhere in the first episode
    assert unknown.at_limit(250) == (2, 2, 1, None, None, None)
    cells = tables._limit_cells([(0, boxed.at_limit(250)), (1, unknown.at_limit(250))])
    assert cells == ["5", "4", "–", "–", "3 (75%)", "–", "s0: 2 of 2, s1: 1 of 2"]
    alone = tables._limit_cells([(0, boxed.at_limit(250))])
    assert alone[2:6] == ["1 (50%)", "1 (50%)", "2 (100%)", "1 (50%)"]
    short = dataclasses.replace(boxed, box_in_start_room=[0, 1])  # a list of another length
    assert short.at_limit(250) == (3, 2, 2, None, None, 1)
    unseen = dataclasses.replace(boxed, box_seen=[1])  # a list of another length
    assert unseen.at_limit(250) == (3, 2, 2, 1, 1, None)


def test_the_random_row_is_of_the_start_states_most_evaluations_played():
    def evaluation(seed: int, random_lengths: list[int] | None) -> Evaluation:
        agent = PolicyEpisodes(mean=250.0, lengths=[250], ended_in_start_room=[1])
        random = None
        if random_lengths is not None:
            n = len(random_lengths)
            random = PolicyEpisodes(mean=250.0, lengths=random_lengths, ended_in_start_room=[1] * n)
        return Evaluation(episodes=1, seed=seed, agent=agent, random=random)

    other, common = evaluation(5, [250, 250, 250]), evaluation(1000, [250, 3])
    counts = tables._random_counts([other, evaluation(1000, None), common], 250)
    assert counts == common.random.at_limit(250)  # not the first, whose seeds differ
    assert tables._random_counts([evaluation(1000, None)], 250) is None
    assert tables._random_counts([], 250) is None


def test_paper_steps_tables_each_task_once_it_has_the_papers_length(
    runs: Path, tmp_path, monkeypatch, capsys
):
    out = str(tmp_path / "r.md")
    with pytest.raises(SystemExit):  # every fixture run is far shorter than the paper's
        report.main([str(runs), "--out", out, "--paper-steps"])
    assert "no run has reached its task's length in the paper yet" in capsys.readouterr().err
    short = dataclasses.replace(report.TASKS["StarMazeArm"], paper_steps=1_000)
    monkeypatch.setitem(report.TASKS, "StarMazeArm", short)
    text = report.main([str(runs), "--out", out, "--paper-steps"])
    assert "| hSFA | **69** (52, 82)" in text
    assert "WallGap_hsfa_s4: at step 1,920 of 2,000,000" in text
    assert "| agent | StarMazeArm | StarMazeArm, paper |" in text  # the others wait


def test_a_task_asked_for_gets_its_column_before_its_runs_have_finished(runs: Path, tmp_path):
    out = str(tmp_path / "r.md")
    text = report.main([str(runs), "--out", out, "--tasks", "StarMazeRandom,StarMazeArm"])
    header = next(line for line in text.splitlines() if line.startswith("| agent |"))
    assert header == (
        "| agent | StarMazeArm | StarMazeArm, paper | StarMazeRandom | StarMazeRandom, paper |"
    )  # the paper's order
    hsfa = next(line for line in text.splitlines() if line.startswith("| hSFA |"))
    assert hsfa.endswith("| 69 (52, 82) | not run yet | 147 (92, 227) |")
    text = report.main([str(runs), "--out", out, "--tasks", "StarMazeArm,WallGap"])
    cnn = next(line for line in text.splitlines() if line.startswith("| NatureCNN |"))
    assert cnn.endswith("| 415 (270, 592) | not run yet | 266 (233, 300) |")  # hSFA ran it

"""The study: its plan, its schedule estimate, and running it on Ray (one node and two)."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from torch.utils.tensorboard import SummaryWriter

from experiments import reproduce
from experiments.registry import (
    EXTRACTORS,
    FITTED,
    LAYOUTS,
    PAPER_EXTRACTORS,
    TASKS,
    parse_run_name,
    run_name,
)
from experiments.runs.files import Claim, ClaimedError, RunFiles, read_scalars
from experiments.study import executor
from experiments.study import plan as study


@pytest.fixture(scope="module")
def two_nodes():
    """A real two-node Ray cluster of one CPU each, shared by the tests that run steps on Ray
    (starting one takes seconds)."""
    from ray.cluster_utils import Cluster

    cluster = Cluster(
        initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False}
    )
    try:
        cluster.add_node(num_cpus=1)
        yield cluster
    finally:
        cluster.shutdown()


def test_small_plan_covers_the_study_and_skips_what_exists(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    scale = study.SCALES["small"]
    steps = study.plan(scale)
    keys = [s.key for s in steps]
    assert len(set(keys)) == len(keys)
    n_train = len(scale.tasks) * len(PAPER_EXTRACTORS) * len(scale.seeds)
    assert len(steps) == 6 + 6 + 6 + 2 * n_train + 3 + 1
    assert sum(s.kind == "train" for s in steps) == n_train
    known = set()
    for step in steps:  # each step comes after the steps it needs
        assert set(step.needs) <= known, step.key
        known.add(step.key)
    assert steps[-1].module_args()[:2] == ["experiments.report", "runs/small"]
    hsfa = next(s for s in steps if s.key == "train/WallGap/hsfa/s0")
    args = hsfa.module_args()
    assert args[args.index("--model") + 1] == "models/small/wallgap_hsfa.pt"
    assert "--precompute-features" in args and "--resume" in args
    assert hsfa.needs == ("fit/wallgap/hsfa",) and hsfa.cpus == 2 and hsfa.threads == 1
    cnn = next(s for s in steps if s.key == "train/WallGap/naturecnn/s0")
    assert cnn.needs == () and cnn.gpu and cnn.threads == 2
    evaluation = next(s for s in steps if s.key == "evaluate/WallGap/hsfa/s0")
    assert evaluation.needs == ("train/WallGap/hsfa/s0",)
    assert evaluation.output == Path("runs/small/WallGap_hsfa_s0/evaluation.json")
    analyses = {s.key: s.args for s in steps if s.kind == "analyze" and not callable(s.args)}
    assert "--per-layer" in analyses["analyze/wallgap/hsfa"]  # the report's per-layer table
    assert "--per-layer" not in analyses["analyze/wallgap/pca"]

    text = study.describe(scale, steps, cores=(2, 16))
    assert "0 already done" in text and "expected time on 16 cores" in text
    first = steps[0].output
    first.parent.mkdir(parents=True)
    first.write_bytes(b"")  # not a walk
    assert not study.plan(scale)[0].done
    layout = next(layout for layout in LAYOUTS.values() if layout.name in first.name)
    walk = {"env_id": np.array(layout.env_id), "episode_starts": np.zeros(1000, bool)}
    with open(first, "wb") as f:  # a shorter walk is not the study's
        np.savez(f, seed=np.array(int("test" in first.name)), **walk)
    assert not study.plan(scale)[0].done
    walk["episode_starts"] = np.zeros(scale.frames, bool)
    with open(first, "wb") as f:
        np.savez(f, seed=np.array(int("test" in first.name)), **walk)
    again = study.plan(scale)
    assert again[0].done and not again[1].done
    assert "1 already done" in study.describe(scale, again)
    assert not again[-1].done  # the report is always rewritten


def test_only_selects_steps_with_what_they_need_and_kept_runs_count_as_trained(
    tmp_path, monkeypatch, capsys
):
    monkeypatch.chdir(tmp_path)
    steps = study.plan(study.SCALES["small"])
    chosen = study.select(steps, ["evaluate/WallGap/hsfa/*"])
    assert [s.key for s in chosen] == [
        "collect/wallgap/train", "fit/wallgap/hsfa",
        "train/WallGap/hsfa/s0", "evaluate/WallGap/hsfa/s0",
        "train/WallGap/hsfa/s1", "evaluate/WallGap/hsfa/s1",
    ]  # fmt: skip
    with pytest.raises(ValueError, match="no step matches 'train/wallgap/\\*'"):
        study.select(steps, ["train/wallgap/*"])  # layouts are lower case, tasks are not
    with pytest.raises(SystemExit):
        reproduce.main(["--scale", "small", "--dry-run", "--only", "nope"])
    assert "no step matches 'nope'" in capsys.readouterr().err
    # a run kept as its records (no agent) is trained, and its kept evaluation is current
    run = RunFiles(Path("runs/small/WallGap_hsfa_s0"))
    run.root.mkdir(parents=True)
    run.curve.write_text(json.dumps({"trained_steps": 15_000, "steps": [], "values": []}))
    (run.root / "evaluation.json").write_text("{}")
    done = {s.key for s in study.plan(study.SCALES["small"]) if s.done}
    assert {"train/WallGap/hsfa/s0", "evaluate/WallGap/hsfa/s0"} <= done
    assert "train/WallGap/hsfa/s1" not in done


def test_scales_match_the_paper_and_say_what_is_reduced(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # nothing done yet
    paper = study.SCALES["paper"]
    assert paper.frames == 80_000 and len(paper.seeds) == 5 and not paper.reduced
    assert paper.train_steps["StarMazeArm"] == 1_000_000
    assert paper.train_steps["FourColoredRooms"] == 2_000_000
    assert study.makespan(study.plan(paper), 2) > 86400  # honest: days on a CPU
    medium = study.SCALES["medium"]
    assert medium.tasks == ("StarMazeArm", "StarMazeRandom") and len(medium.seeds) == 3
    assert min(medium.train_steps.values()) >= 300_000 and "300,000" in medium.reduced
    assert medium.path("models", "x.pt") == paper.path("models", "x.pt")  # shared fits


def _step(key, seconds, needs=(), cpus=1):
    return study.Step(key, key, ["x"], None, seconds, needs=needs, cpus=cpus)


def test_paper_fast_trains_every_task_at_its_length_and_extractors_swaps_the_agents(
    tmp_path, monkeypatch, capsys
):
    monkeypatch.chdir(tmp_path)
    steps = reproduce.main(["--scale", "paper-fast", "--dry-run"])
    trains = [s for s in study.plan(study.SCALES["paper-fast"]) if s.kind == "train"]
    assert {tuple(s.key.split("/")[1:3]) for s in trains} == {
        (task, extractor) for task in TASKS for extractor in ("hsfa", "pca")
    } and len(trains) == len(TASKS) * 2 * 3
    for step in trains:
        args = step.module_args()
        assert args[args.index("--steps") + 1] == str(TASKS[step.key.split("/")[1]].paper_steps)
    assert steps == []  # a dry run runs nothing
    cnn_only = dataclasses.replace(
        study.SCALES["paper-fast"], extractors=("naturecnn", "customcnn")
    )
    for scale in (study.SCALES["paper-fast"], cnn_only):  # the table keeps every agent's row
        report_args = study.plan(scale)[-1].module_args()
        for flag in ("--paper-rows", "--extractors"):
            assert report_args[report_args.index(flag) + 1] == ",".join(PAPER_EXTRACTORS)
        # each task's runs once they have the paper's length; the medium scale's report
        # writes the representations section of docs/results.md, this one its read-outs
        assert "--paper-steps" in report_args and "--min-steps" not in report_args
        assert "--analyses" not in report_args and "--readouts" in report_args
    paper = study.plan(study.SCALES["paper"])[-1].module_args()  # it owns the representations
    assert "--paper-steps" in paper and "--analyses" in paper and "--readouts" not in paper
    out = capsys.readouterr().out
    assert "train/WallGap/pca/s2" in out and "naturecnn" not in out
    reproduce.main(["--scale", "paper-fast", "--extractors", "naturecnn,customcnn", "--dry-run"])
    out = capsys.readouterr().out
    assert "train/WallGap/naturecnn/s2" in out and "train/WallGap/pca" not in out
    with pytest.raises(SystemExit):
        reproduce.main(["--scale", "paper-fast", "--extractors", "nope", "--dry-run"])
    assert "unknown extractor(s) nope" in capsys.readouterr().err


def test_makespan_respects_cores_and_dependencies(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    a, b = _step("a", 10), _step("b", 10)
    assert study.makespan([a, b], 2) == 10
    assert study.makespan([a, b], 1) == 20
    assert study.makespan([a, _step("c", 5, needs=("a",))], 4) == 15
    wide = _step("w", 10, cpus=2)  # takes both cores: the other step waits
    assert study.makespan([wide, _step("n", 10)], 2) == 20
    assert study.makespan([_step("big", 10, cpus=8)], 2) == 10  # capped at the cores there are
    with pytest.raises(ValueError, match="cores must be positive"):
        study.makespan([a], 0)
    many = study.plan(study.SCALES["small"])
    assert study.makespan(many, 64) < study.makespan(many, 2)


def test_naturecnn_analysis_uses_the_best_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    scale = study.SCALES["small"]
    for seed, final in [(0, 900.0), (1, 300.0)]:
        writer = SummaryWriter(f"runs/small/StarMazeArm_naturecnn_s{seed}/tb")
        for step, value in zip([128, 256], [1000.0, final], strict=True):
            writer.add_scalar("rollout/ep_len_mean", value, step)
        writer.close()
    steps = [s for s in study.plan(scale) if s.key.endswith("/naturecnn") and s.kind == "analyze"]
    args = steps[0].module_args()  # resolved when the step starts
    assert Path(args[args.index("--model") + 1]).name == "StarMazeArm_naturecnn_s1"
    assert "train/StarMazeArm/naturecnn/s1" in steps[0].needs
    with pytest.raises(FileNotFoundError, match="no naturecnn run on WallGap"):
        steps[1].module_args()


def test_bad_scale_address_and_busy_runs_folder_fail_before_any_work(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit):
        reproduce.main(["--scale", "huge"])
    assert "invalid choice: 'huge'" in capsys.readouterr().err
    with socket.socket() as s:  # a port that nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    for address, message in [
        (f"127.0.0.1:{port}", f"no Ray cluster answers at 127.0.0.1:{port}"),
        ("nohost", "is not HOST:PORT"),
    ]:
        with pytest.raises(SystemExit):
            reproduce.main(["--scale", "smoke", "--address", address])
        assert message in capsys.readouterr().err
    with Claim(Path("runs/smoke/.study.lock"), "runs/smoke (a study)"):
        with pytest.raises(SystemExit):
            reproduce.main(["--scale", "smoke"])
        err = capsys.readouterr().err
        assert f"runs/smoke (a study) is being written by another process (pid {os.getpid()}" in err
    assert not Path("data").exists()  # nothing ran
    with pytest.raises(SystemExit):
        reproduce.main(["--scale", "smoke", "--dry-run", "--cores", "0"])
    assert "argument --cores: must be at least 1, got 0" in capsys.readouterr().err


def test_study_lock_takes_over_the_claim_of_a_dead_process(tmp_path):
    killed = {"host": socket.gethostname(), "pid": 12345, "started": "then", "command": "x"}
    (tmp_path / ".study.lock").write_text(json.dumps(killed))  # no process holds it
    lock = tmp_path / ".study.lock"
    with Claim(lock, "the study") as claim:
        assert claim.took_over == killed
        assert json.loads(lock.read_text())["pid"] == os.getpid()
        with pytest.raises(
            ClaimedError, match=f"the study is .* another process \\(pid {os.getpid()}"
        ):
            Claim(lock, "the study").acquire()
    with Claim(lock, "the study") as again:  # released: free, and no claim left in it
        assert again.took_over is None


@pytest.mark.xdist_group("ray")
def test_a_failed_step_stops_only_what_needs_it_and_sigterm_stops_the_rest(two_nodes, tmp_path):
    # one local Ray for both: a failure, what needs it and what does not; then SIGTERM, while
    # the study waits for a step that sleeps, stops the study as Ctrl-C does, and that step
    # after it has saved its progress, as a training saves a checkpoint
    fails, works = ["json.tool", "--nope"], ["json.tool", "--help"]  # --nope: exit 2 at once
    (tmp_path / "saver.py").write_text(
        "import pathlib, signal, sys, time\n"
        "def stop(signum, frame):\n"
        "    time.sleep(2)  # a training's last update and checkpoint\n"
        "    pathlib.Path('saved').write_text(signal.Signals(signum).name)\n"
        "    sys.exit(75)\n"
        "signal.signal(signal.SIGTERM, stop)\n"
        "time.sleep(60)\n"
    )
    sleeps = ["saver"]
    steps = [
        study.Step("a", "fails", fails, None, 1),
        study.Step("b", "needs a", works, None, 1, needs=("a",)),
        study.Step("c", "independent", works, None, 1),
        study.Step("r", "report", works, None, 1, needs=("b", "c"), despite_failures=True),
        study.Step("s", "sleeps", sleeps, None, 1),
    ]
    lines = []

    def report(line: str) -> None:
        lines.append(line)
        if " ok: r (" in line:  # the study then waits for "s" alone
            threading.Timer(1.0, os.kill, (os.getpid(), signal.SIGTERM)).start()

    assert two_nodes.address  # another study's cluster: a local study starts its own beside it
    before, began = signal.getsignal(signal.SIGTERM), time.monotonic()
    interrupt = signal.signal(signal.SIGINT, signal.SIG_IGN)  # as `nohup ... &` starts it
    try:
        with pytest.raises(executor.StudyStopped) as stopped:  # a KeyboardInterrupt
            executor.execute(steps, cpus=2, cwd=tmp_path, log_dir=Path("logs"), report=report)
    finally:
        signal.signal(signal.SIGINT, interrupt)
    assert (tmp_path / "saved").read_text() == "SIGTERM"  # it saved, and then the study ended
    assert stopped.value.signum == signal.SIGTERM  # reproduce exits 143 for it
    assert time.monotonic() - began < 50
    assert signal.getsignal(signal.SIGTERM) is before  # as it was before
    out = "\n".join(lines)
    assert "FAILED: a (exit 2); its output: " in out
    assert "unrecognized arguments: --nope" in (tmp_path / "logs" / "a.log").read_text()
    assert f"rerun it with: cd {tmp_path} && " in out and "-m json.tool --nope" in out
    assert "not run: b (needs a)" in out and " ok: c (" in out and " ok: r (" in out
    assert "stopping: 1 step(s) still to run or running" in out
    assert not any(" s (" in line or ": s " in line for line in lines)  # stopped, not ended
    ps = subprocess.run(["pgrep", "-f", "--", "-m saver"], capture_output=True)
    assert ps.returncode == 1, "the sleeping step outlived the study"  # 1: none found
    assert (
        "stopped with the study: SIGTERM sent, and it exited with status 75"
        in (tmp_path / "logs" / "s.log").read_text()
    )


def test_a_step_stopped_after_saving_its_progress_is_stopped_not_failed(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # run_step enters the study's folder
    exits = iter([os.EX_TEMPFAIL, 1])  # a training's exit on SIGTERM; any other error
    monkeypatch.setattr(executor, "_run_until_stopped", lambda *args: next(exits))
    step = study.Step("t", "a training", ["json.tool", "--help"], None, 1)
    stopped = executor.run_step(step, str(tmp_path), "logs", False, 1)
    assert (stopped.status, stopped.returncode, stopped.ok) == ("stopped", os.EX_TEMPFAIL, False)
    assert executor.run_step(step, str(tmp_path), "logs", False, 1).status == "failed"
    after = study.Step("e", "its evaluation", ["json.tool", "--help"], None, 1, needs=("t",))
    assert executor.run_step(after, str(tmp_path), "logs", False, 1, stopped).status == "skipped"


@pytest.mark.slow
@pytest.mark.xdist_group("ray")
def test_a_tiny_study_runs_on_a_two_node_cluster(two_nodes, tmp_path, monkeypatch, capsys):
    # the smoke scale cut to one fitted agent of 256 steps: every kind of step (collect, fit,
    # analysis, train, evaluate, report) runs; test_commands parses every step of every full
    # scale, and test_naturecnn_analysis_uses_the_best_run plans the analysis of an agent
    tiny = replace(
        study.SCALES["smoke"],
        train_steps={"StarMazeArm": 256},
        extractors=("hsfa",),
        reduced="test: 1,000 frames, 256 PPO steps, hSFA",
    )
    monkeypatch.setitem(study.SCALES, "smoke", tiny)
    monkeypatch.chdir(tmp_path)
    results = reproduce.main(["--scale", "smoke", "--address", two_nodes.address])
    out = capsys.readouterr().out
    steps = study.plan(tiny)
    assert {s.kind for s in steps} == {"collect", "fit", "analyze", "train", "evaluate", "report"}
    assert all(r.ok for r in results) and len(results) == len(steps)
    assert len({r.node_id for r in results}) == 2  # both nodes ran steps
    assert f"[{len(steps)}/{len(steps)} done" in out and "left]" in out
    report = Path("reports/smoke/results.md").read_text()
    assert "StarMazeArm" in report and "hSFA" in report
    assert all(s.done for s in study.plan(tiny) if not s.always)
    assert Path("logs/smoke/train_StarMazeArm_hsfa_s0.log").is_file()


def _kill_when_checkpointed(run: RunFiles, stop: threading.Event) -> None:
    """Kill the training process of ``run`` (relative to this folder) once it has written a
    checkpoint; only this test's, not another's with the same relative --run-dir."""
    here = os.getcwd()
    while not stop.is_set():
        if run.checkpoint.is_file():
            found = [
                pid
                for pid in subprocess.run(
                    ["pgrep", "-f", "--", f"--run-dir {run.root}"], capture_output=True, text=True
                ).stdout.split()
                if _cwd(pid) == here
            ]
            for pid in found:
                os.kill(int(pid), signal.SIGKILL)
            if found:
                return
        time.sleep(0.2)


def _cwd(pid: str) -> str | None:
    try:
        return os.readlink(f"/proc/{pid}/cwd")
    except OSError:  # gone, or another user's
        return None


def test_a_study_run_without_its_report_step_says_how_to_write_the_results(
    tmp_path, monkeypatch, capsys
):
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(reproduce, "execute", lambda steps, **kw: [])
    reproduce.main(["--scale", "smoke", "--only", "collect/*"])
    out = capsys.readouterr().out.splitlines()[-1]
    assert out.startswith("steps done; --only left the report out: once every step it reads")
    assert "update reports/smoke/results.md with python -m " in out
    assert "experiments.report runs/smoke --out reports/smoke/results.md" in out
    reproduce.main(["--scale", "smoke", "--only", "report"])
    assert capsys.readouterr().out.splitlines()[-1] == (
        "study done; results: reports/smoke/results.md"
    )


@pytest.mark.slow
@pytest.mark.xdist_group("ray")
def test_a_killed_training_step_resumes_and_finished_steps_stay(
    two_nodes, pca_file, tmp_path, monkeypatch
):
    # the study's kill and resume, once, on its cheapest training: PCA features, 2048 steps
    monkeypatch.chdir(tmp_path)
    smoke = {s.key: s for s in study.plan(study.SCALES["smoke"])}
    Path("in.json").write_text("{}")  # a finished step: a quick one that writes its output
    collect = study.Step("copy", "copy in.json", ["json.tool", "in.json", "out.json"],
                         Path("out.json"), 1)  # fmt: skip
    train = smoke["train/StarMazeArm/pca/s0"]
    args = train.module_args()
    model = Path(args[args.index("--model") + 1])
    model.parent.mkdir(parents=True)
    shutil.copy(pca_file, model)  # what fit/starmaze/pca would write
    args[args.index("--steps") + 1] = "2048"
    # in this process: no worker start (the workers' own kill tests are in test_training)
    in_process = ["--n-envs", "2", "--vec-env", "dummy", "--checkpoint-every", "256"]
    train = replace(train, args=[*args, *in_process])
    run = RunFiles(Path("runs/smoke/StarMazeArm_pca_s0"))
    on = dict(address=two_nodes.address, log_dir=Path("logs"), report=print)

    stop = threading.Event()
    killer = threading.Thread(target=_kill_when_checkpointed, args=(run, stop), daemon=True)
    killer.start()
    first = executor.execute([collect, train], **on)
    stop.set()
    assert [r.status for r in first] == ["ok", "failed"]
    assert "experiments.train" in first[1].command and Path(first[1].log).is_file()
    made = collect.output.stat().st_mtime_ns
    stopped_at = int(read_scalars(run.tensorboard, "time/fps")[0][-1])
    assert 0 < stopped_at < 2048

    again = executor.execute([collect, train], **on)
    assert [r.key for r in again] == [train.key] and again[0].ok  # the finished step was kept
    assert collect.output.stat().st_mtime_ns == made
    log = Path(again[0].log).read_text()
    assert "resuming runs/smoke/StarMazeArm_pca_s0 at step" in log
    steps, _ = read_scalars(run.tensorboard, "time/fps")
    assert steps[-1] == 2048 and len(steps) == len(set(steps))  # the curve went on


def test_registry_opens_no_gl_context_and_names_what_agents_build():
    import sys

    import agents

    code = (
        "import sys, experiments.registry, experiments.study.plan; "
        "print(sorted(m for m in ('torch', 'pyglet', 'miniworld', 'stable_baselines3', 'ray') "
        "if m in sys.modules))"
    )
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert loaded.stdout.strip() == "[]", loaded.stderr
    # the table's plain data agrees with the recipes that hold each kind's behaviour
    assert list(EXTRACTORS) == list(agents.RECIPES)
    assert set(FITTED) == {name for name, r in agents.RECIPES.items() if r.fitted}
    for name, extractor in EXTRACTORS.items():
        recipe = agents.RECIPES[name]
        options = recipe.options_class()
        assert extractor.mlp_policy == (recipe.fitted or recipe.precomputed(options)), name


def test_the_light_modules_copies_of_the_rollout_match_agents():
    from agents import PAPER_PPO_KWARGS, Rollout
    from experiments.runs.files import DEFAULT_ROLLOUT, rollout_label

    def settings(rollout: Rollout) -> dict:
        return {"n_envs": rollout.n_envs, "ppo": {**PAPER_PPO_KWARGS, "n_steps": rollout.n_steps}}

    assert rollout_label(settings(Rollout())) == DEFAULT_ROLLOUT
    assert rollout_label(settings(Rollout.paper_exact())) == "paper-exact"
    assert rollout_label(settings(Rollout(n_envs=4))) == "4x32"
    assert study.TRAIN_CPUS == Rollout().workers  # a training step's CPUs: its render workers


def test_every_extractor_has_the_rates_its_steps_need():
    needed = {f"ppo_{name}" for name in EXTRACTORS}
    needed |= {f"{kind}_{name}" for name in FITTED for kind in ("fit", "analyze")}
    assert needed <= set(study.RATES), sorted(needed - set(study.RATES))


def test_run_names_parse_back_and_file_names_come_from_the_layout():
    for task in TASKS:
        for extractor in EXTRACTORS:
            assert parse_run_name(run_name(task, extractor, 12)) == (task, extractor, 12)
    assert parse_run_name(run_name("MiniWorld-StarMazeArm-v0", "hsfa", 3)) == (
        "StarMazeArm", "hsfa", 3
    )  # fmt: skip
    assert parse_run_name("StarMazeArm_hsfa") is None
    steps = study.plan(study.SCALES["smoke"])
    outs = {str(s.output) for s in steps if s.kind in ("collect", "fit")}
    for layout in study.SCALES["smoke"].layouts:
        assert any(o.endswith(LAYOUTS[layout].data_file("train")) for o in outs)
        assert any(o.endswith(LAYOUTS[layout].model_file("hsfa")) for o in outs)


@pytest.mark.xdist_group("ray")  # a Ray of its own beside the shared cluster
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG")
def test_a_step_whose_worker_dies_gets_sigterm_so_it_can_finish_its_checkpoint(tmp_path):
    (tmp_path / "step.py").write_text(
        "import pathlib, signal, time\n"
        "def stop(signum, frame):\n"
        "    pathlib.Path('got').write_text(signal.Signals(signum).name)\n"
        "    raise SystemExit(0)\n"
        "signal.signal(signal.SIGTERM, stop)\n"
        "pathlib.Path('started').touch()\n"
        "time.sleep(60)\n"
    )
    worker = (  # a stand-in for the Ray worker: starts the step as run_step does, then dies
        "import os, subprocess, sys, time\n"
        f"launch = {executor._LAUNCH!r}\n"
        "subprocess.Popen([sys.executable, '-c', launch, str(os.getpid()), 'step'])\n"
        "while not os.path.exists('started'): time.sleep(0.05)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    subprocess.run([sys.executable, "-c", worker], cwd=tmp_path, env=env, timeout=60, check=True)
    for _ in range(200):
        if (tmp_path / "got").exists():
            break
        time.sleep(0.05)
    assert (tmp_path / "got").read_text() == "SIGTERM"

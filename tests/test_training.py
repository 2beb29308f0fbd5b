"""The default rollout: worker processes, the one-file agent, interruption and resuming."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from functools import partial
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv

import envs  # noqa: F401  (registers the ids)
from agents import (
    AtomicCheckpoint,
    FeatureVecEnv,
    HSFAExtractor,
    Rollout,
    WorkerDiedError,
    WorkerVecEnv,
    make_ppo,
    pixel_agent,
)
from experiments import bench_eval, bench_ppo, profile_summary, train
from experiments.cli.machine import cpu_model
from experiments.runs import vec_env
from experiments.runs.files import RunFiles

ENV = "MiniWorld-StarMazeArm-v0"
REPO = Path(__file__).resolve().parents[1]


def short_episodes(n_envs: int, cls: type, **kwargs) -> object:
    """``n_envs`` monitored StarMazeArm copies whose episodes end after 6 steps."""
    return make_vec_env(
        partial(vec_env._make_task, ENV, max_episode_steps=6),
        n_envs=n_envs,
        seed=5,
        vec_env_cls=cls,
        vec_env_kwargs=kwargs,
    )


@pytest.mark.parametrize("with_features", [False, True])
def test_worker_vec_env_gives_what_a_dummy_vec_env_gives(with_features, hsfa_file):
    wrap = partial(FeatureVecEnv, extractor_class=HSFAExtractor, model=str(hsfa_file))
    workers = short_episodes(3, WorkerVecEnv, n_workers=2, wrap=wrap if with_features else None)
    dummy = short_episodes(3, DummyVecEnv)
    if with_features:
        dummy = wrap(dummy)
    # frames are equal; features nearly (batches of 2 and 1 round differently from one of 3)
    same = partial(np.allclose, rtol=1e-5, atol=1e-5) if with_features else np.array_equal
    try:
        assert [s.stop - s.start for s in workers.slices] == [2, 1]
        assert workers.observation_space == dummy.observation_space
        assert same(workers.reset(), dummy.reset())
        rng, ended = np.random.default_rng(0), False
        for _ in range(8):  # past the end of the first episodes
            actions = rng.integers(3, size=3)
            got, expected = workers.step(actions), dummy.step(actions)
            ended |= bool(got[2].any())
            assert same(got[0], expected[0])
            for a, b in zip(got[1:3], expected[1:3], strict=True):
                assert np.array_equal(a, b)
            for a, b in zip(got[3], expected[3], strict=True):
                assert a.keys() == b.keys()
                if "terminal_observation" in a:
                    assert same(a["terminal_observation"], b["terminal_observation"])
        assert ended  # episodes ended and were reset
        assert workers.get_attr("spec") == dummy.get_attr("spec")
        for i in range(3):
            workers.set_attr("marker", 10 + i, indices=[i])
        assert workers.get_attr("marker", indices=[2, 0]) == [12, 10]
        assert workers.env_method("get_wrapper_attr", "marker", indices=[1, 2]) == [11, 12]
    finally:
        workers.close()
        dummy.close()


def test_a_dead_worker_is_named_and_the_others_are_stopped():
    env = short_episodes(4, WorkerVecEnv, n_workers=2)
    env.reset()
    victim, other = env.processes[1], env.processes[0]
    os.kill(victim.pid, signal.SIGKILL)
    victim.join(5)
    with pytest.raises(
        WorkerDiedError, match=r"worker 1 \(pid \d+, environments 2 to 3\) was killed by SIGKILL"
    ):
        env.step(np.zeros(4, dtype=int))
    assert not other.is_alive()
    env.close()  # closing after a death is quiet


def test_rollout_keeps_the_paper_update_and_rejects_what_does_not_divide_it():
    assert (Rollout().n_envs, Rollout().n_steps, Rollout().workers) == (16, 8, 2)
    assert Rollout.paper_exact().n_steps == 128 and Rollout.paper_exact().is_paper_exact
    assert Rollout(n_envs=2, workers=3).workers == 2  # at most a worker per environment
    with pytest.raises(
        ValueError, match="does not divide the rollout of 128 steps; choose one of 1, 2, 4"
    ):
        Rollout(n_envs=3)


def test_pixel_agent_acts_as_the_feature_agent_on_raw_observations(hsfa_file, tmp_path):
    fast = make_ppo(
        vec_env.make_env(ENV, 2, seed=0),
        "hsfa",
        hsfa_file,
        precompute_features=True,
        seed=0,
        n_epochs=2,
    )
    fast.learn(256)
    raw_space = gym.make(ENV).observation_space
    hsfa_copy = tmp_path / "hsfa.pt"
    shutil.copy(hsfa_file, hsfa_copy)
    pixel_agent(fast, raw_space, hsfa_copy, HSFAExtractor).save(tmp_path / "agent.zip")
    hsfa_copy.unlink()  # the zip alone must suffice
    loaded = PPO.load(tmp_path / "agent.zip")
    assert isinstance(loaded.policy.features_extractor, HSFAExtractor)
    assert loaded.num_timesteps == 256

    env = gym.make(ENV)
    obs, _ = env.reset(seed=3)
    raw, feats = [], []
    extractor = FeatureVecEnv(DummyVecEnv([lambda: gym.make(ENV)]), HSFAExtractor, model=hsfa_file)
    for t in range(12):
        raw.append(obs)
        feats.append(extractor.features(obs[None])[0])
        obs = env.step(t % 3)[0]
    raw, feats = np.stack(raw), np.stack(feats)  # (12, 60, 80, 3) uint8 and (12, 32)
    actions, _ = loaded.predict(raw, deterministic=True)
    assert np.array_equal(actions, fast.predict(feats, deterministic=True)[0])
    with torch.no_grad():
        p_pixels = loaded.policy.get_distribution(loaded.policy.obs_to_tensor(raw)[0]).distribution
        p_feats = fast.policy.get_distribution(torch.as_tensor(feats)).distribution
    assert torch.allclose(p_pixels.probs, p_feats.probs, atol=1e-6)
    assert loaded.predict(raw[0])[0] in (0, 1, 2)  # one frame as gym.make gives it


def test_a_stop_request_checkpoints_at_the_next_step_and_a_second_signal_stops_at_once(
    tmp_path,
):
    from agents import AtomicCheckpoint, GracefulStop, StoppedNow

    class Model:  # what AtomicCheckpoint uses of a PPO
        num_timesteps = 272

        def save(self, path):
            Path(path).write_text(f"step {self.num_timesteps}")

    stop = GracefulStop()
    checkpoint = AtomicCheckpoint(tmp_path / "checkpoint.zip", 1000, stop=stop)
    checkpoint.model = Model()
    checkpoint.next_save = 1000
    before = signal.getsignal(signal.SIGINT)
    with stop:
        assert checkpoint._on_step() and not (tmp_path / "checkpoint.zip").exists()
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.01)  # the handler runs here: a request, no exception
        assert stop.requested == "SIGINT"
        assert checkpoint._on_step() is False  # ends learn() ...
        assert (tmp_path / "checkpoint.zip").read_text() == "step 272"  # ... saved first
        with pytest.raises(StoppedNow, match="SIGINT, then SIGTERM"):
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.01)
    assert signal.getsignal(signal.SIGINT) is before
    with stop:  # a closed terminal (SIGHUP) stops training as SIGTERM does
        os.kill(os.getpid(), signal.SIGHUP)
        time.sleep(0.01)
        assert stop.requested == "SIGHUP"


def _children(pid: int) -> list[int]:
    """The child processes of ``pid``, from /proc."""
    tasks = Path(f"/proc/{pid}/task").glob("*")
    return [int(c) for task in tasks for c in (task / "children").read_text().split()]


def _start_training(run_dir: Path, hsfa_file: Path, *extra: str) -> subprocess.Popen:
    argv = [
        sys.executable, "-m", "experiments.train", "--env", ENV, "--extractor", "hsfa",
        "--model", str(hsfa_file), "--precompute-features", "--steps", "1000000",
        "--checkpoint-every", "256", "--threads", "1", "--no-progress", "--run-dir", str(run_dir),
        *extra,
    ]  # fmt: skip
    return subprocess.Popen(
        argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def _wait_for_checkpoint(run: RunFiles, proc: subprocess.Popen, after: int = 0) -> int:
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()
        if run.checkpoint.is_file():
            step = PPO.load(run.checkpoint).num_timesteps
            if step > after:
                return step
        time.sleep(0.5)
    proc.kill()
    raise AssertionError("no checkpoint within 120 s")


@pytest.mark.slow
def test_a_killed_worker_or_sigterm_stops_training_with_a_message_and_resume_continues(
    hsfa_file, tmp_path
):
    run = RunFiles(tmp_path / "run")
    proc = _start_training(run.root, hsfa_file)
    periodic = _wait_for_checkpoint(run, proc)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == os.EX_TEMPFAIL  # stopped on request, nothing lost
    assert "SIGTERM: stopping after this step to save a checkpoint" in err
    assert "training stopped: the process got SIGTERM" in err and "--resume" in err

    before = PPO.load(run.checkpoint).num_timesteps
    assert before > periodic  # saved where it stopped, not at the last periodic checkpoint
    assert f"holds step {before:,}" in err
    proc = _start_training(run.root, hsfa_file, "--resume")
    _wait_for_checkpoint(run, proc, after=before)
    # the workers are children of multiprocessing's forkserver, a child of the trainer
    workers = [w for child in _children(proc.pid) for w in _children(child)]
    assert len(workers) == 2, workers
    os.kill(workers[1], signal.SIGKILL)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 1
    assert "environment worker" in err and "was killed by SIGKILL" in err
    assert "python -m experiments.train" in err and "--resume" in err
    assert f"resuming {run.root} at step {before}" in out
    assert not any(Path(f"/proc/{p}").exists() for p in workers)  # no worker left behind

    # kill -9 of the trainer itself: its workers see the pipe close and exit
    # (a checkpoint newer than the one on disk: the new run's workers are running)
    on_disk = PPO.load(run.checkpoint).num_timesteps
    proc = _start_training(run.root, hsfa_file, "--resume")
    _wait_for_checkpoint(run, proc, after=on_disk)
    workers = [w for child in _children(proc.pid) for w in _children(child)]
    proc.kill()
    proc.communicate(timeout=30)
    deadline = time.monotonic() + 30
    while any(Path(f"/proc/{p}").exists() for p in workers) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert workers and not any(Path(f"/proc/{p}").exists() for p in workers)

    checkpoint = PPO.load(run.checkpoint).num_timesteps
    train.main(
        [
            "--env", ENV, "--extractor", "hsfa", "--model", str(hsfa_file),
            "--precompute-features", "--steps", str(checkpoint + 128), "--no-progress",
            "--run-dir", str(run.root), "--resume",
        ]
    )  # fmt: skip
    assert PPO.load(run.final).num_timesteps == checkpoint + 128


def test_training_arguments_that_break_the_schedule_fail_at_once(hsfa_file, tmp_path, capsys):
    base = ["--model", str(hsfa_file), "--steps", "128", "--run-dir", str(tmp_path / "r")]
    cases = {
        ("--n-envs", "3"): "--n-envs: n_envs=3 does not divide the rollout of 128 steps",
        ("--threads", "0"): "--threads: must be at least 1, got 0",
        ("--workers", "0"): "--workers: must be at least 1, got 0",
        (
            "--paper-exact",
            "--n-envs",
            "4",
        ): "--paper-exact steps one environment, but --n-envs is 4",
        ("--vec-env", "dummy", "--workers", "4"): "not for --vec-env dummy: drop --workers",
        ("--paper-exact", "--workers", "2"): "not for --paper-exact: drop --workers",
    }
    for extra, message in cases.items():
        with pytest.raises(SystemExit):
            train.main([*base, *extra])
        assert message in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_paper_exact_is_one_environment_of_128_steps_in_this_process(hsfa_file, tmp_path, capsys):
    run = train.main(
        ["--model", str(hsfa_file), "--precompute-features", "--paper-exact", "--steps", "128",
         "--no-progress", "--run-dir", str(tmp_path / "r")]
    )  # fmt: skip
    settings = run.read_settings()
    assert settings["paper_exact"] and settings["rollout"] == "paper-exact: 1 env x 128 steps"
    assert (settings["n_envs"], settings["ppo"]["n_steps"], settings["workers"]) == (1, 128, 0)
    assert PPO.load(run.checkpoint).n_steps == 128
    # resuming it with the default rollout would change its schedule: refused, naming the flag
    with pytest.raises(SystemExit):
        train.main(["--model", str(hsfa_file), "--precompute-features", "--steps", "256",
                    "--no-progress", "--run-dir", str(run.root), "--resume"])  # fmt: skip
    assert "resume it with its own settings (--paper-exact)" in capsys.readouterr().err


def test_bench_ppo_measures_both_setups_and_their_ratio(hsfa_file, capsys):
    rates = bench_ppo.main(
        [
            "--configs",
            "bare",
            "hsfa-fast",
            "--steps",
            "128",
            "--repeats",
            "1",
            "--hsfa",
            str(hsfa_file),
        ]
    )
    assert set(rates) == {(s, c) for s in ("default", "paper-exact") for c in ("bare", "hsfa-fast")}
    assert all(r > 0 for r in rates.values())
    out = capsys.readouterr().out
    assert "hsfa-fast: default / paper-exact = " in out and "16 envs x 8 steps, 2 workers" in out


def test_bench_eval_times_the_old_and_new_evaluation_of_one_agent(hsfa_file, tmp_path, capsys):
    run = tmp_path / "run"
    flags = ["--steps", "128", "--n-envs", "2", "--vec-env", "dummy", "--no-progress"]
    train.main(["--model", str(hsfa_file), "--precompute-features", *flags, "--run-dir", str(run)])
    # seed 8: a short random episode (386 steps)
    times = bench_eval.main([str(run), "--episodes", "1", "--seed", "8", "--n-envs", "1"])
    plays = {f"{who}, {how}" for who in ("agent", "random") for how in ("old", "new")}
    assert set(times) == plays | {"random, cached"} and all(t > 0 for t in times.values())
    assert times["random, cached"] < times["random, new"] / 10  # read back, not replayed
    out = capsys.readouterr().out
    assert "agent: old / new wall time = " in out and "CPUs" in out
    with pytest.raises(SystemExit):
        bench_eval.main([str(tmp_path / "nothing")])
    assert "train one first: make starmaze" in capsys.readouterr().err


def test_profile_summary_sorts_py_spy_samples_by_activity(tmp_path, capsys):
    raw = tmp_path / "train.txt"
    worker = 'process 2:"python -c forkserver";_serve (worker_env.py:73)'
    raw.write_text(
        f"{worker};step (base_vec_env.py:1);render_obs (miniworld.py:9) 6\n"
        f"{worker};step (x.py:1);FeatureVecEnv.features (feature_env.py:71) 3\n"
        'process 1:"python -m experiments.train --steps 9";learn (a.py:1);PPO.train (ppo.py:2) 1\n'
        "garbage line\n"
    )
    samples = profile_summary.main([str(raw)])
    assert samples == {
        "worker: rendering": 6,
        "worker: hSFA features, other": 3,
        "trainer: PPO update": 1,
    }  # the command line's "--steps" is not a step
    assert "| worker: rendering | 60.0% |" in capsys.readouterr().out
    raw.write_text("")
    with pytest.raises(SystemExit):
        profile_summary.main([str(raw)])
    assert "holds no py-spy samples" in capsys.readouterr().err


def test_cpu_model_names_the_processor_and_its_vector_extensions(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nmodel name\t: AMD EPYC 7B13\nflags\t\t: fpu avx2\n")
    assert cpu_model(info).startswith("AMD EPYC 7B13, no AVX-512, ")
    info.write_text("model name\t: Intel(R) Xeon(R)\nflags\t: avx2 avx512f\n")
    assert cpu_model(info).startswith("Intel(R) Xeon(R), AVX-512, ")


def test_run_json_records_each_machine_a_run_trained_on_and_the_report_names_them(
    hsfa_file, tmp_path, monkeypatch
):
    from experiments.reporting.tables import machines_note
    from experiments.runs import training
    from experiments.runs.files import find_runs, recorded_machines

    args = ["--model", str(hsfa_file), "--precompute-features", "--paper-exact", "--no-progress",
            "--run-dir", str(tmp_path / "StarMazeArm_hsfa_s0")]  # fmt: skip
    run = train.main([*args, "--steps", "128"])
    assert run.read_settings()["machines"] == [cpu_model()]
    monkeypatch.setattr(training, "cpu_model", lambda: "Other CPU, no AVX-512, 2 CPUs")
    train.main([*args, "--steps", "256", "--resume"])
    train.main([*args, "--steps", "384", "--resume"])  # the same machine again: listed once
    machines = [cpu_model(), "Other CPU, no AVX-512, 2 CPUs"]
    assert run.read_settings()["machines"] == machines
    # a hand-written entry is kept: one name as a string; what is not a name is left out
    run.write_settings({**run.read_settings(), "machines": [None, cpu_model()]})
    assert recorded_machines(run.read_settings()) == [cpu_model()]
    run.write_settings({**run.read_settings(), "machines": cpu_model()})
    train.main([*args, "--steps", "512", "--resume"])
    assert run.read_settings()["machines"] == machines
    # no episode ended in 384 steps: give both runs a kept curve for the report to read
    shutil.rmtree(run.tensorboard)
    bare = tmp_path / "WallGap_pca_s1"  # a run from before machines were recorded
    bare.mkdir()
    (bare / "run.json").write_text('{"env": "MiniWorld-WallGap-v0", "extractor": "pca", "seed": 1}')
    for folder in (run.root, bare):
        (folder / "curve.json").write_text('{"steps": [128], "values": [300.0]}')
    runs, _ = find_runs(tmp_path)
    assert [r.machines for r in runs] == [tuple(machines), ()]
    assert machines_note(runs) == (
        f" Trained on: {min(machines)} (1 run); {max(machines)} (1 run); not recorded (1 run)."
    )
    assert machines_note(runs[1:]) == ""  # none recorded: the docs' prose names the machine


def test_a_signal_during_a_checkpoint_takes_effect_once_both_files_are_written(tmp_path):
    class Stop(Exception):
        pass

    class Model:  # what AtomicCheckpoint uses of a PPO
        num_timesteps = 256

        def save(self, path):
            Path(path).write_text("checkpoint")

    def save_state():  # the online hSFA's state, saved just before the checkpoint
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.01)  # the handler would run here
        (tmp_path / "state").write_text("state")

    def stop(signum, frame):
        raise Stop

    checkpoint = AtomicCheckpoint(tmp_path / "checkpoint.zip", 128, also=save_state)
    checkpoint.model = Model()
    checkpoint.next_save = 128
    previous = signal.signal(signal.SIGTERM, stop)
    try:
        with pytest.raises(Stop):  # delivered after the save
            checkpoint._on_rollout_start()
        assert signal.getsignal(signal.SIGTERM) is stop  # the handler is back
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert (tmp_path / "state").read_text() == "state"
    assert (tmp_path / "checkpoint.zip").read_text() == "checkpoint"


def test_a_new_agent_refused_once_the_environments_are_open_leaves_no_monitor_files(
    pca_file, tmp_path, monkeypatch, capsys
):
    from experiments.runs import training

    def refuse(*args, **kwargs):
        raise ValueError("these PPO settings are refused")

    monkeypatch.setattr(training, "make_ppo", refuse)
    run = tmp_path / "run"
    args = ["--extractor", "pca", "--model", str(pca_file), "--precompute-features"]
    with pytest.raises(SystemExit):
        train.main([*args, "--n-envs", "2", "--vec-env", "dummy", "--run-dir", str(run)])
    assert "these PPO settings are refused" in capsys.readouterr().err
    assert not (run / "monitor").exists()

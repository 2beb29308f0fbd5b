"""Evaluate a trained agent beside a random policy: mean, min and max episode length.

    python -m experiments.evaluate runs/StarMazeArm_hsfa_s0 --episodes 100
    python -m experiments.evaluate path/to/model.zip --env MiniWorld-StarMazeArm-v0

RUN_OR_MODEL is a run directory of experiments.train (its latest saved model) or an SB3
zip; a zip outside a run directory needs --env. A run's model.zip acts on raw observations
whichever path trained it; a checkpoint of a --precompute-features run is given the run's
features. An agent of --algo recurrent-ppo (the run's run.json says so; a zip outside a run is
recognised by its policy) carries its LSTM state from step to step, afresh with each
episode. The agent samples its actions as in training (the paper's numbers are
training-time episode lengths); --deterministic takes the most likely action instead.

Episode i is reset with seed --seed + i and samples its actions from a generator of the same
seed, whichever of the --n-envs environments plays it (experiments.runs.episodes), so the lengths
do not depend on --n-envs, and both policies play the same start states. The random policy's
lengths for an environment and seeds never change: they are kept in --random-cache and read
back.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from agents import HPARAM_METRICS, algorithm_of
from envs.base import ACTION_NAMES
from experiments.cli.interrupts import run_command
from experiments.cli.options import (
    non_negative_int,
    output_file,
    output_folder,
    positive_int,
    random_seed,
    torch_device,
)
from experiments.registry import (
    PAPER_EXTRACTORS,
    PAPER_TABLE,
    TASKS,
    extractor_title,
    recipe,
    short_name,
)
from experiments.reporting.records import Evaluation, PolicyEpisodes
from experiments.reporting.video import FORMATS, check_video_format, record_episodes, write_video
from experiments.runs.episodes import evaluate, random_baseline
from experiments.runs.files import (
    EPISODE_SCHEME,
    Claim,
    ClaimedError,
    RunFiles,
    check_writable,
    claim_run,
    load_run_agent,
    resolve_agent,
)
from experiments.runs.vec_env import task_ids

__all__ = ["RANDOM_CACHE", "main", "run_verdict", "stuck_line"]

#: where the random policy's episode lengths are kept, per environment and seeds
RANDOM_CACHE = Path("data/random_baselines")


def _resolve(target: Path, env_id: str | None) -> tuple[Path, dict[str, Any], RunFiles | None]:
    """The model zip, the run settings (with ``env_id`` as its env) and the run (if any)
    that RUN_OR_MODEL names."""
    model, run = resolve_agent(target)
    settings = run.read_settings() if run.settings.is_file() else None
    if settings is None:
        if env_id is None:
            raise ValueError(f"{model} is not in a run directory: pass --env")
        settings, run = {"env": env_id, "precompute_features": False}, None
    elif env_id is not None and env_id != settings["env"]:
        print(
            f"{run.root} was trained on {settings['env']}: its evaluation on {env_id} is "
            "printed, not recorded in the run",
            flush=True,
        )
        settings = {**settings, "env": env_id, "transfer": True}
    return model, settings, run


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.evaluate",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("target", metavar="RUN_OR_MODEL", type=Path)
    parser.add_argument("--episodes", type=positive_int, default=100)
    parser.add_argument("--env", default=None, help="gymnasium id (default: the run's)")
    parser.add_argument(
        "--seed", type=random_seed, default=1000, help="episode i is seeded with SEED + i"
    )
    parser.add_argument("--deterministic", action="store_true", help="most likely actions")
    parser.add_argument("--no-random", action="store_true", help="skip the random baseline")
    parser.add_argument(
        "--n-envs", type=positive_int, default=16, help="environments played at once"
    )
    parser.add_argument(
        "--workers", type=non_negative_int, default=2, help="processes that step them (0: this)"
    )
    parser.add_argument(
        "--random-cache",
        type=output_folder,
        default=RANDOM_CACHE,
        help=f"folder of the random policy's kept episode lengths (default {RANDOM_CACHE})",
    )
    parser.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the run's earlier evaluation.json (and --video)",
    )
    parser.add_argument(
        "--checkpoint",
        action="store_true",
        help="evaluate a run that is still training: its latest checkpoint",
    )
    parser.add_argument(
        "--video",
        type=output_file,
        default=None,
        help=f"also write the first episodes as a video ({', '.join(FORMATS)}): the agent's "
        "view beside the top view with its path",
    )
    parser.add_argument(
        "--video-episodes", type=positive_int, default=None, help="episodes in --video (default 1)"
    )
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--device", type=torch_device, default="auto")
    return parser


def _claim(run: RunFiles, overwrite: bool, checkpoint: bool) -> Claim | None:
    """The run's claim, held while it is evaluated so that no training changes its agent
    meanwhile (None: a training holds it and ``checkpoint`` allows that). ValueError for an
    evaluation.json that would be replaced without ``overwrite``, or a run in training."""
    if run.evaluation.is_file() and not overwrite:
        try:
            saved = Evaluation.read(run.evaluation)
            what = f" ({saved.episodes} episodes, seed {saved.seed})"
        except ValueError:
            what = ""
        raise ValueError(f"{run.evaluation} exists{what}: pass --overwrite to replace it")
    try:
        return claim_run(run.root).acquire()
    except ClaimedError as err:
        if checkpoint:
            return None
        raise ValueError(
            f"{err}. Its agent is not final: evaluate it when the training ends, or pass "
            "--checkpoint to evaluate its latest checkpoint"
        ) from None


def _feature_wrap(
    agent: Any, model_path: Path, settings: dict[str, Any], run: RunFiles | None, device: str
) -> Any:
    """For a checkpoint of a --precompute-features run, the FeatureVecEnv wrapper that gives
    it the run's features; None for an agent on raw observations."""
    if len(agent.observation_space.shape) != 1:
        return None
    if run is None:
        raise ValueError(
            f"{model_path} acts on precomputed features: evaluate it through its run "
            "directory, or evaluate the run's model.zip"
        )
    kind = recipe(settings["extractor"])
    options = kind.options_class.from_record(settings)
    wrap = kind.checkpoint_wrap(
        options, run.root, agent.num_timesteps, run.checked_feature_model, device
    )
    if wrap is None:
        raise ValueError(
            f"{model_path} acts on features that the {kind.name} extractor does not compute "
            "from frames; evaluate the run's model.zip"
        )
    return wrap


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.video is None and args.video_episodes is not None:
        parser.error("--video-episodes is for --video: name the video file too")
    if args.video is not None:
        try:
            check_video_format(args.video)
        except ValueError as err:
            parser.error(f"--video: {err}")
        if args.video.exists() and not args.overwrite:
            parser.error(f"--video {args.video} exists: pass --overwrite to replace it")
    claim = None
    try:
        model_path, settings, run = _resolve(args.target, args.env)
        if settings["env"] not in task_ids():
            raise ValueError(
                f"unknown env {settings['env']!r}; choose one of: {', '.join(task_ids())}"
            )
        if run is not None:
            replace = args.overwrite or settings.get("transfer", False)  # nothing is written
            if not settings.get("transfer"):  # before any episode
                fix = "make it writable, or copy the run and evaluate the copy"
                check_writable(run.root, run.evaluation, fix=fix)
            claim = _claim(run, replace, args.checkpoint)
            if args.target.is_dir() and claim is None:  # in training: its checkpoint
                model_path = run.checkpoint
            elif args.target.is_dir():  # its latest agent, now that no training can change it
                model_path = run.latest_model() or model_path
        agent = load_run_agent(model_path, settings, device=args.device)
        device = "cpu" if args.workers else args.device  # workers compute features on CPU
        wrap = _feature_wrap(agent, model_path, settings, run, device)
    except (ValueError, FileNotFoundError) as err:
        if claim is not None:
            claim.release()
        parser.error(str(err))
    summary = None
    try:
        summary = _evaluate_and_record(args, agent, model_path, settings, run, wrap)
        if args.video is not None:
            seeds = range(args.seed, args.seed + min(args.video_episodes or 1, args.episodes))
            frames = record_episodes(agent, settings["env"], seeds, wrap, args.deterministic)
            written = write_video(frames, args.video)
            print(f"video of {len(seeds)} episode(s), {len(frames)} frames: {written}")
        return summary
    except KeyboardInterrupt:
        done = "; the evaluation was written, the video not" if summary is not None else ""
        parser.exit(130, f"{parser.prog}: interrupted{done or '; nothing was written'}\n")
    except (ValueError, OSError) as err:  # the video: the evaluation itself was written
        parser.error(f"{err}; the evaluation was written, the video not")
    finally:
        if claim is not None:
            claim.release()


def _evaluate_and_record(
    args: argparse.Namespace,
    agent: Any,
    model_path: Path,
    settings: dict[str, Any],
    run: RunFiles | None,
    wrap: Any,
) -> dict[str, Any]:
    """Play both policies, print the table, write evaluation.json into the run (if any)."""
    env_id, seeds = settings["env"], range(args.seed, args.seed + args.episodes)
    policy = "deterministic" if args.deterministic else "stochastic"
    print(f"{env_id}: {args.episodes} episodes per policy, seeds {args.seed}.., {model_path}")
    progress = not args.no_progress
    results = {
        "agent": evaluate(
            agent, env_id, seeds, args.n_envs, args.workers, wrap, args.deterministic, progress
        )
    }
    if not args.no_random:
        results["random"], cache = random_baseline(
            env_id, args.seed, args.episodes, args.random_cache, args.n_envs, args.workers
        )
    entries = {key: PolicyEpisodes(**e.summary(ACTION_NAMES)) for key, e in results.items()}
    record = Evaluation(
        env=env_id,
        model=str(model_path),
        episodes=args.episodes,
        seed=args.seed,
        policy=policy,
        scheme=EPISODE_SCHEME,
        n_envs=min(args.n_envs, args.episodes),
        agent_file=model_path.name,
        agent_steps=int(agent.num_timesteps),
        algorithm=algorithm_of(agent).name,
        random_cache=None if args.no_random else str(cache),
        **entries,
    )
    _print_table(entries, policy)
    stuck = stuck_line(entries["agent"], env_id)
    if stuck:
        print(stuck)
    if run is not None and not settings.get("transfer"):
        record.write(run.evaluation)
        _log_evaluation(run, record)
        verdict = run_verdict(run, env_id, record.agent.mean)
        if verdict:
            print(verdict)
    return record.to_dict()


def _print_table(entries: dict[str, PolicyEpisodes], policy: str) -> None:
    """Mean, min and max episode length and action shares of each policy."""
    actions = "".join(f"{name:>13}" for name in ACTION_NAMES)
    print(f"{'policy':<22}{'mean':>8}{'min':>7}{'max':>7}   (episode length)   {actions}")
    names = {"agent": f"agent ({policy})", "random": "random"}
    for key, e in entries.items():
        print(
            f"{names[key]:<22}{e.mean:8.1f}{e.min:7d}{e.max:7d}"
            f"{'':22}" + "".join(f"{x:13.1%}" for x in (e.actions or {}).values())
        )


def _log_evaluation(run: RunFiles, record: Evaluation) -> None:
    """The evaluation's mean as a scalar of the run's TensorBoard logs, at the agent's step:
    the metric the HParams tab shows beside the training mean (runs kept without their logs
    are left alone)."""
    if not run.tensorboard.is_dir():
        return
    from torch.utils.tensorboard import SummaryWriter

    with SummaryWriter(str(run.tensorboard)) as writer:
        writer.add_scalar(HPARAM_METRICS[1], record.agent.mean, record.agent_steps)


def stuck_line(episodes: PolicyEpisodes, env_id: str) -> str:
    """How many of the agent's episodes that ran to the task's limit ended in the room they
    began in, and of those how many with the box elsewhere, and how many saw the box, where
    that is recorded (:meth:`PolicyEpisodes.at_limit`); "" if none ran to it or it is not
    recorded."""
    task = TASKS.get(short_name(env_id))
    counts = None if task is None else episodes.at_limit(task.episode_limit)
    if counts is None or not counts.failed:
        return ""
    line = (
        f"{counts.failed} of {counts.episodes} episodes ran to the {task.episode_limit}-step "
        f"limit; {counts.stayed} of them ended in the room they began in"
    )
    if counts.stayed_away is not None:
        line += f", {counts.stayed_away} of those with the box in another room"
    if counts.saw is not None:
        line += f"; the box came into view in {counts.saw} of the {counts.failed}"
    return line


def run_verdict(run: RunFiles, env_id: str, evaluated: float) -> str:
    """Whether the run learned its task (its final training mean, by the task's thresholds),
    its evaluation beside the paper's cell of its extractor (of hSFA for one the paper did not
    train), and for a run that did not learn, the command that says why; "" for a task outside
    the paper's table or a run without its curve."""
    task = TASKS.get(short_name(env_id))
    try:
        curve = run.read_curve()
    except ValueError:
        curve = {"values": []}
    values = curve["values"]
    if task is None or not values:
        return ""
    steps = curve.get("trained_steps") or curve["steps"][-1]
    try:
        settings = run.read_settings()
        n_envs = int(settings.get("n_envs") or 1)
    except ValueError:
        settings, n_envs = {}, 1
    if not run.final.is_file():  # its checkpoint was evaluated: the run has not ended
        return (
            f"UNFINISHED: {run.root} stopped at step {steps:,}, before its end (no model.zip); "
            f"the evaluation {evaluated:.1f} is of that checkpoint. Continue it: its train "
            "command with --resume"
        )
    verdict = task.verdict(values[-1], steps, n_envs)
    paper = settings.get("extractor") if settings.get("extractor") in PAPER_EXTRACTORS else "hsfa"
    mean, low, high = PAPER_TABLE[paper][task.name]
    line = (
        f"{verdict.upper()}: final training mean {values[-1]:.1f} (learned <= {task.learned_at:g}),"
        f" evaluation {evaluated:.1f}; the paper's {extractor_title(paper)}: {mean:g} "
        f"({low:g} to {high:g})"
    )
    if verdict == "too short":
        return (
            f"TOO SHORT TO TELL: {steps:,} steps in {n_envs} environment(s), fewer than one "
            f"episode's limit ({task.episode_limit:,}) each, so the training mean "
            f"{values[-1]:.1f} is of the episodes that ended early; evaluation "
            f"{evaluated:.1f}. Train longer (--resume --steps N)"
        )
    if verdict != "learned":
        line += (
            f"\nwhy not: python -m experiments.diagnose {run.root}"
            "\nwhat to try: another --seed, or the settings in docs/reliability.md"
        )
    return line


if __name__ == "__main__":
    run_command(main, "python -m experiments.evaluate")

"""Run a study's steps on Ray: local cores by default, or an existing cluster.

    results = execute(steps, address=None)      # a local Ray on this machine's cores

Every step becomes one Ray task that runs its command in a subprocess, with the step's CPUs
(and a GPU where the cluster has one and the step uses it) declared as the task's resources,
its torch threads set, and its output written to ``logs/<key>.log`` under the study's log
folder. A task receives the results of the steps it needs and does not run if one of them
failed, so independent steps go on after a failure. Finished steps are not submitted at all.

A cluster needs the project installed on every node (``make install``, the same path) and the
study's folders (``data/``, ``models/``, ``reports/``, ``runs/``, ``logs/``) on a file system
that every node shares, since each step reads the files earlier steps wrote.
"""

from __future__ import annotations

import contextlib
import os
import shlex
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from experiments.reporting.records import Session, StepOutcome, StudyRecord
from experiments.study.plan import Step, duration, makespan

__all__ = [
    "ClusterUnreachableError",
    "StepResult",
    "StudyLog",
    "StudyStopped",
    "check_address",
    "execute",
]


class ClusterUnreachableError(ConnectionError):
    """No Ray cluster answers at the given address."""


class StudyStopped(KeyboardInterrupt):
    """The study got SIGTERM (stopped as by Ctrl-C); ``signum`` says which signal."""

    def __init__(self, signum: int) -> None:
        super().__init__(f"the study got {signal.Signals(signum).name}")
        self.signum = signum


@dataclass(frozen=True)
class StepResult:
    """How one step ended.

    Attributes:
        key: the step's key.
        status: "ok", "failed" (non-zero exit; see ``log``), "stopped" (a signal stopped it
            after it saved its progress: exit status ``os.EX_TEMPFAIL``, as a training does,
            so a rerun continues it) or "skipped" (a step it needs did not finish).
        returncode: the command's exit status (None unless it ran).
        seconds: its wall time.
        log: the file holding its output.
        command: the command line, to rerun it by hand.
        node: the host it ran on.
        node_id: the Ray node it ran on ("" outside Ray).
    """

    key: str
    status: str
    returncode: int | None = None
    seconds: float = 0.0
    log: str = ""
    command: str = ""
    node: str = ""
    node_id: str = ""

    @property
    def ok(self) -> bool:
        return self.status == "ok"


def _log_path(log_dir: Path, key: str) -> Path:
    return log_dir / (key.replace("/", "_") + ".log")


#: runs ``python -m ...`` after asking the kernel to send it SIGTERM when its parent (the Ray
#: worker) dies (Linux), so that stopping the study or losing a worker leaves no step running;
#: SIGTERM rather than SIGKILL lets a training finish the checkpoint it may be writing
_LAUNCH = (
    "import ctypes, os, signal, sys\n"
    "if sys.platform.startswith('linux'):\n"
    "    ctypes.CDLL(None).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG\n"
    "    if os.getppid() != int(sys.argv[1]):\n"
    "        sys.exit(1)\n"
    "os.execv(sys.executable, [sys.executable, '-m', *sys.argv[2:]])"
)


def run_step(
    step: Step, cwd: str, log_dir: str, gpu: bool, cpus: int, *needed: StepResult
) -> StepResult:
    """Run ``step``'s command in ``cwd`` (the body of its Ray task; also callable directly).

    The command gets ``min(step.threads, cpus)`` torch threads (``OMP_NUM_THREADS``), so a
    step given fewer cores than it asked for does not oversubscribe them. Never raises: any
    error becomes a "failed" result whose log says what happened.
    """
    log = _log_path(Path(cwd) / log_dir, step.key)
    failed = [r.key for r in needed if not r.ok]
    if failed and not step.despite_failures:
        return StepResult(step.key, "skipped", log=str(log), command=f"needs {', '.join(failed)}")
    with _interruptible():
        return _run_logged(step, cwd, log, gpu, cpus)


def _run_logged(step: Step, cwd: str, log: Path, gpu: bool, cpus: int) -> StepResult:
    """:func:`run_step`'s work once the step is to run: its command, logged to ``log``."""
    began = time.perf_counter()
    try:
        os.chdir(cwd)  # a Ray worker starts elsewhere; relative paths are the study's
        log.parent.mkdir(parents=True, exist_ok=True)
        args = step.module_args()  # may read earlier results (the best NatureCNN run)
        threads = str(max(1, min(step.threads, cpus)))
        env = {
            **os.environ,
            "OMP_NUM_THREADS": threads,
            "MKL_NUM_THREADS": threads,
            "MPLBACKEND": "Agg",
            "PYTHONUNBUFFERED": "1",
        }
        if not gpu:
            env["CUDA_VISIBLE_DEVICES"] = ""
        command = f"cd {shlex.quote(cwd)} && {shlex.join([sys.executable, '-m', *args])}"
        with open(log, "ab") as out:
            out.write(f"$ {command}\n".encode())
            out.flush()
            argv = [sys.executable, "-c", _LAUNCH, str(os.getpid()), *args]
            code = _run_until_stopped(argv, cwd, env, out)
    except Exception as err:
        with contextlib.suppress(OSError):
            with open(log, "a") as out:
                out.write(f"the step could not run: {type(err).__name__}: {err}\n")
        return StepResult(
            step.key, "failed", None, time.perf_counter() - began, str(log),
            f"(no command: {type(err).__name__}: {err})", socket.gethostname(), _ray_node_id(),
        )  # fmt: skip
    return StepResult(
        step.key,
        "ok" if code == 0 else "stopped" if code == os.EX_TEMPFAIL else "failed",
        code,
        time.perf_counter() - began,
        str(log),
        command,
        socket.gethostname(),
        _ray_node_id(),
    )


#: seconds a stopped step's command has to save its progress after SIGTERM (a training's
#: next update and its checkpoint) before it is killed
STOP_GRACE_S = 120.0


@contextlib.contextmanager
def _interruptible() -> Iterator[None]:
    """Within it SIGINT raises KeyboardInterrupt, as Ray's cancel of a running task needs (a
    study started in the background, ``nohup ... &``, passes its workers SIGINT ignored);
    the handler before is restored after."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, before)


def _run_until_stopped(argv: list[str], cwd: str, env: dict[str, str], out: Any) -> int:
    """Run ``argv`` with its output to ``out``; its exit status. Interrupted (Ray's cancel
    of a stopping study, Ctrl-C), it sends the command SIGTERM and gives it
    :data:`STOP_GRACE_S` to save its progress before killing it, then re-raises."""
    child = subprocess.Popen(argv, cwd=cwd, env=env, stdout=out, stderr=subprocess.STDOUT)
    try:
        while True:  # short waits: an interrupt is raised between them
            with contextlib.suppress(subprocess.TimeoutExpired):
                return child.wait(timeout=1.0)
    except BaseException:
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, signal.SIG_IGN)  # a repeated cancel: the wait goes on
        child.terminate()
        try:
            code = child.wait(timeout=STOP_GRACE_S)
            how = f"it exited with status {code}"
        except subprocess.TimeoutExpired:
            child.kill()
            child.wait()
            how = f"it was killed after {STOP_GRACE_S:.0f} s (its unsaved progress is lost)"
        out.write(f"stopped with the study: SIGTERM sent, and {how}\n".encode())
        raise


def _stop_steps(ray: Any, refs: Sequence[Any], report: Callable[[str], None]) -> None:
    """Cancel the steps still waiting or running, and wait while the running commands save
    their progress (a training checkpoints): Ray kills a worker's processes outright when it
    shuts down. A second signal ends the wait."""
    running = [ref for ref in refs if not ray.wait([ref], timeout=0)[0]]
    if not running:
        return
    report(
        f"stopping: {len(running)} step(s) still to run or running; trainings save a "
        "checkpoint first (each step's log says how it stopped)"
    )
    for ref in running:
        with contextlib.suppress(Exception):
            ray.cancel(ref, force=False)
    with contextlib.suppress(Exception):
        ray.wait(running, num_returns=len(running), timeout=STOP_GRACE_S + 10)


def _ray_node_id() -> str:
    try:
        import ray

        return ray.get_runtime_context().get_node_id() if ray.is_initialized() else ""
    except Exception:  # outside a Ray worker
        return ""


def check_address(address: str, timeout: float = 5.0) -> None:
    """Raise :class:`ClusterUnreachableError` unless something listens at ``host:port``.

    ``"auto"`` (a cluster started on this machine with ``ray start``) is left to Ray.
    """
    if address == "auto":
        return
    host, sep, port = address.removeprefix("ray://").rpartition(":")
    if not sep or not port.isdigit():
        raise ClusterUnreachableError(
            f"--address {address!r} is not HOST:PORT (e.g. 10.0.0.5:6379, as `ray start --head` "
            "prints) or 'auto'"
        )
    try:
        socket.create_connection((host, int(port)), timeout=timeout).close()
    except OSError as err:
        raise ClusterUnreachableError(
            f"no Ray cluster answers at {address} ({err.strerror or err}); start one with "
            "`ray start --head` on the head node, or leave out --address to run on this machine"
        ) from err


class StudyLog:
    """Keeps ``study-<scale>.json`` (:class:`experiments.reporting.records.StudyRecord`) beside a
    study's runs: how each step ended and the study's sessions.

    Each call of :func:`execute` is a session (its start, wall time, CPUs); the study's wall
    time is their sum. Written atomically after every step, so a killed study keeps it; an
    earlier record in ``path`` is continued (a damaged one is started afresh).
    """

    def __init__(self, path: Path, scale: str | None = None, reduced: str | None = None) -> None:
        self.path = Path(path)
        try:
            self.record = StudyRecord.read(self.path)
        except (OSError, ValueError):
            self.record = StudyRecord()
        self.record.scale = scale if scale is not None else self.record.scale
        self.record.reduced = reduced if reduced is not None else self.record.reduced

    def start(self, cpus: int, nodes: int) -> None:
        self._began = time.perf_counter()
        started = time.strftime("%Y-%m-%d %H:%M:%S")
        self.record.sessions.append(Session(started=started, cpus=cpus, nodes=nodes, wall_s=0.0))
        self.write()

    def add(self, result: StepResult) -> None:
        self.record.steps[result.key] = StepOutcome(
            status=result.status,
            seconds=round(result.seconds, 1),
            node=result.node,
            finished=time.strftime("%Y-%m-%d %H:%M:%S"),
        )
        self.record.sessions[-1].wall_s = round(time.perf_counter() - self._began, 1)
        self.write()

    def write(self) -> None:
        self.record.write(self.path)


def _dependents(key: str, steps: Iterable[Step]) -> set[str]:
    """Keys of the steps that need ``key``, directly or through others (despite_failures
    steps still run and are not counted)."""
    steps = list(steps)
    found: set[str] = set()
    frontier = {key}
    while frontier:
        frontier = {
            s.key
            for s in steps
            if s.key not in found and not s.despite_failures and frontier & set(s.needs)
        }
        found |= frontier
    return found


def _init_ray(address: str | None, cpus: int | None) -> Any:
    try:
        import ray
    except ImportError:
        raise ImportError(
            "experiments.reproduce runs its steps on Ray, which is not installed: "
            "pip install -e '.[study]' (make install does)"
        ) from None

    if address is not None:
        check_address(address)
        try:
            ray.init(address=address, log_to_driver=False, configure_logging=False)
        except ConnectionError as err:
            raise ClusterUnreachableError(
                f"could not join the Ray cluster at {address}: {err}"
            ) from err
    else:
        ray.init(
            address="local",  # a new cluster, even where another one runs on this machine
            num_cpus=cpus or os.cpu_count(),
            include_dashboard=False,
            log_to_driver=False,
            configure_logging=False,
        )
    return ray


def execute(
    steps: Sequence[Step],
    address: str | None = None,
    cpus: int | None = None,
    log_dir: Path = Path("logs/study"),
    cwd: Path | None = None,
    report: Callable[[str], None] = print,
    record: StudyLog | None = None,
) -> list[StepResult]:
    """Run the steps not yet done on Ray, each after the steps it needs.

    Args:
        address: a running Ray cluster (``HOST:PORT`` or ``"auto"``); None starts a local
            Ray with ``cpus`` CPUs (default: this machine's).
        log_dir: where each step's output goes, relative to ``cwd``.
        cwd: the folder commands run in (default the current one); on a cluster a path every
            node shares.
        report: receives one line per finished step and the progress.
        record: where to keep how the steps ended and the session's wall time.

    Returns:
        The result of every step that was to run, in plan order.
    """
    cwd = (cwd or Path.cwd()).resolve()
    todo = [s for s in steps if not s.done]
    if not todo:
        return []
    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.getsignal(signal.SIGTERM)
    ray = _init_ray(address, cpus)
    got: list[int] = []

    def interrupt(signum: int, frame: Any) -> None:
        got.append(signum)
        raise StudyStopped(signum)

    if main_thread:  # SIGTERM stops the study as Ctrl-C does (instead of Ray's handler)
        signal.signal(signal.SIGTERM, interrupt)
    refs: dict[str, Any] = {}
    try:
        nodes, cpu_nodes, gpu_nodes = _node_cpus(ray)
        total_cpus = int(sum(cpu_nodes))
        _submit(ray, todo, cwd, log_dir, cpu_nodes, gpu_nodes, refs)
        if record is not None:
            record.start(total_cpus, len(nodes))
        results = _collect(ray, refs, todo, total_cpus, report, record)
        return [results[s.key] for s in todo]
    except KeyboardInterrupt as stop:  # Ray re-raises a signal in its wait as its own
        with contextlib.suppress(KeyboardInterrupt):  # a second signal ends the wait
            _stop_steps(ray, list(refs.values()), report)
        if got and not isinstance(stop, StudyStopped):
            raise StudyStopped(got[-1]) from None
        raise
    finally:
        if main_thread:  # before the shutdown: a signal during it goes to the old handler
            signal.signal(signal.SIGTERM, signal.SIG_DFL if previous is None else previous)
        ray.shutdown()


def _node_cpus(ray: Any) -> tuple[list[dict], list[float], list[float]]:
    """The cluster's live nodes, the CPUs of each and those of each node with a GPU; raises
    :class:`ClusterUnreachableError` when no node has a CPU."""
    nodes = [n for n in ray.nodes() if n.get("Alive")]
    cpu_nodes = [n["Resources"].get("CPU", 0) for n in nodes]
    gpu_nodes = [n["Resources"].get("CPU", 0) for n in nodes if n["Resources"].get("GPU")]
    if max(cpu_nodes, default=0) < 1:
        raise ClusterUnreachableError(
            "the Ray cluster has no node with a CPU to run steps on; start one with "
            "`ray start --address HEAD:PORT --num-cpus N`"
        )
    return nodes, cpu_nodes, gpu_nodes


def _submit(
    ray: Any,
    todo: Sequence[Step],
    cwd: Path,
    log_dir: Path,
    cpu_nodes: list[float],
    gpu_nodes: list[float],
    refs: dict[str, Any],
) -> None:
    """Submit one Ray task per step, each given the refs of the steps it needs, into ``refs``
    by step key (as they are submitted: a stop meanwhile cancels those)."""
    task = ray.remote(run_step)
    for step in todo:
        gpu = bool(gpu_nodes) and step.gpu
        # a task runs on one node: a step wanting more cores than the largest (GPU) node
        # has gets that node's cores, and its threads are capped to them
        cpus = int(min(step.cpus, max(gpu_nodes if gpu else cpu_nodes)))
        needed = [refs[n] for n in step.needs if n in refs]
        refs[step.key] = task.options(
            num_cpus=cpus, num_gpus=1 if gpu else 0, name=step.key, max_retries=0
        ).remote(step, str(cwd), str(log_dir), gpu, cpus, *needed)


def _collect(
    ray: Any,
    refs: dict[str, Any],
    todo: Sequence[Step],
    total_cpus: int,
    report: Callable[[str], None],
    record: StudyLog | None,
) -> dict[str, StepResult]:
    """Wait for the tasks as they finish, recording and reporting each with the progress and
    an estimate of the time left; returns the results by step key."""
    by_ref = {ref: key for key, ref in refs.items()}
    remaining = {s.key: s for s in todo}
    results: dict[str, StepResult] = {}
    began = time.perf_counter()
    pending = list(refs.values())
    while pending:
        ready, pending = ray.wait(pending, num_returns=1)
        key = by_ref[ready[0]]
        try:
            result: StepResult = ray.get(ready[0])
        except ray.exceptions.RayError as err:  # its worker or node was lost
            result = StepResult(key, "failed", None, log="", command=f"(Ray: {err})")
        results[key] = result
        remaining.pop(key, None)  # dependents of a failure were dropped already
        if not result.ok:  # what needs it will not run: leave it out of the estimate
            for later in _dependents(key, remaining.values()):
                remaining.pop(later, None)
        if record is not None:
            record.add(result)
        left = makespan(list(remaining.values()), total_cpus)
        progress = (
            f"[{len(results)}/{len(todo)} done, {duration(time.perf_counter() - began)} "
            f"so far, about {duration(left)} left]"
        )
        report(_result_line(key, result, progress))
    return results


def _result_line(key: str, result: StepResult, progress: str) -> str:
    """The report of step ``key``'s ``result``, after ``progress``."""
    if result.status == "ok":
        return f"{progress} ok: {key} ({duration(result.seconds)} on {result.node})"
    if result.status == "failed":
        code = result.returncode
        how = (
            "did not run" if code is None
            else f"killed by {signal.Signals(-code).name}" if code < 0
            else f"exit {code}"
        )  # fmt: skip
        return (
            f"{progress} FAILED: {key} ({how}); its output: "
            f"{result.log or '-'}\n    rerun it with: {result.command}"
        )
    if result.status == "stopped":
        return (
            f"{progress} stopped: {key}, by a signal, after saving its progress; "
            f"rerun the study to continue it (its output: {result.log or '-'})"
        )
    return f"{progress} not run: {key} ({result.command})"

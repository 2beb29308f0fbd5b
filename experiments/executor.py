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

import json
import os
import shlex
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from experiments.study import Step, _duration, makespan

__all__ = [
    "ClusterUnreachableError",
    "StepResult",
    "StudyLock",
    "StudyLockedError",
    "StudyRecord",
    "check_address",
    "execute",
]


class ClusterUnreachableError(ConnectionError):
    """No Ray cluster answers at the given address."""


class StudyLockedError(RuntimeError):
    """Another study is writing the same runs folder."""


@dataclass(frozen=True)
class StepResult:
    """How one step ended.

    Attributes:
        key: the step's key.
        status: "ok", "failed" (non-zero exit; see ``log``) or "skipped" (a step it needs
            failed).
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


def run_step(
    step: Step, cwd: str, log_dir: str, gpu: bool, cpus: int, *needed: StepResult
) -> StepResult:
    """Run ``step``'s command in ``cwd`` (the body of its Ray task; also callable directly).

    The command gets ``min(step.threads, cpus)`` torch threads (``OMP_NUM_THREADS``), so a
    step given fewer cores than it asked for does not oversubscribe them.
    """
    os.chdir(cwd)  # a Ray worker starts elsewhere; relative paths are the study's
    log = _log_path(Path(log_dir), step.key)
    failed = [r.key for r in needed if not r.ok]
    if failed and not step.despite_failures:
        return StepResult(step.key, "skipped", log=str(log), command=f"needs {', '.join(failed)}")
    try:
        args = step.module_args()
    except (FileNotFoundError, ValueError) as err:  # a step planned from earlier results
        log.parent.mkdir(parents=True, exist_ok=True)
        log.write_text(f"could not build the command: {err}\n")
        return StepResult(step.key, "failed", 1, log=str(log), node=socket.gethostname())
    argv = [sys.executable, "-m", *args]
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
    log.parent.mkdir(parents=True, exist_ok=True)
    began = time.perf_counter()
    with open(log, "ab") as out:
        out.write(f"$ {shlex.join(argv)}\n".encode())
        out.flush()
        done = subprocess.run(argv, cwd=cwd, env=env, stdout=out, stderr=subprocess.STDOUT)
    code = done.returncode
    return StepResult(
        step.key,
        "ok" if code == 0 else "failed",
        code,
        time.perf_counter() - began,
        str(log),
        f"cd {shlex.quote(cwd)} && {shlex.join(['python', '-m', *args])}",
        socket.gethostname(),
        _ray_node_id(),
    )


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


class StudyLock:
    """An exclusive claim on a study's runs folder: ``<folder>/.study.lock``, made with O_EXCL.

    The file records the claiming process (host, pid, start time, command). A claim by a
    process of this host that no longer exists is stale and taken over; a claim from another
    host is refused, naming it (delete the file if that study is gone).
    """

    def __init__(self, folder: Path) -> None:
        self.path = Path(folder) / ".study.lock"
        self.took_over: dict[str, Any] | None = None

    def _holder(self) -> dict[str, Any]:
        try:
            return json.loads(self.path.read_text())
        except (OSError, ValueError):
            return {}

    def _alive(self, holder: dict[str, Any]) -> bool:
        if holder.get("host") != socket.gethostname():
            return True  # cannot tell: assume it runs
        try:
            os.kill(int(holder.get("pid", -1)), 0)
        except ProcessLookupError:
            return False
        except (PermissionError, ValueError, TypeError):
            return True
        return True

    def acquire(self) -> StudyLock:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        me = {
            "host": socket.gethostname(),
            "pid": os.getpid(),
            "started": time.strftime("%Y-%m-%d %H:%M:%S"),
            "command": shlex.join(sys.argv),
        }
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                holder = self._holder()
                if self._alive(holder):
                    raise StudyLockedError(
                        f"{self.path.parent} is being written by another study (pid "
                        f"{holder.get('pid', '?')} on {holder.get('host', '?')}, started "
                        f"{holder.get('started', '?')}: {holder.get('command', '?')}); wait for "
                        f"it to end, or delete {self.path} if it is gone"
                    ) from None
                self.took_over = holder
                self.path.unlink(missing_ok=True)
                continue
            with os.fdopen(fd, "w") as f:
                json.dump(me, f)
            return self
        raise StudyLockedError(f"could not claim {self.path}: another study claims it too")

    def release(self) -> None:
        if self._holder().get("pid") == os.getpid():
            self.path.unlink(missing_ok=True)

    def __enter__(self) -> StudyLock:
        return self.acquire()

    def __exit__(self, *exc: object) -> None:
        self.release()


class StudyRecord:
    """``study.json`` beside a study's runs: how each step ended and the study's sessions.

    Each call of :func:`execute` is a session (its start, wall time, CPUs); the study's wall
    time is their sum. Written atomically after every step, so a killed study keeps it.
    """

    def __init__(self, path: Path, meta: dict[str, Any] | None = None) -> None:
        self.path = Path(path)
        try:
            self.data = json.loads(self.path.read_text())
        except (OSError, ValueError):
            self.data = {}
        self.data.update(meta or {})
        self.data.setdefault("sessions", [])
        self.data.setdefault("steps", {})

    def start(self, cpus: int, nodes: int) -> None:
        self._began = time.perf_counter()
        session = {"started": time.strftime("%Y-%m-%d %H:%M:%S"), "cpus": cpus, "nodes": nodes}
        self.data["sessions"].append({**session, "wall_s": 0.0})
        self.write()

    def add(self, result: StepResult) -> None:
        self.data["steps"][result.key] = {
            "status": result.status,
            "seconds": round(result.seconds, 1),
            "node": result.node,
            "finished": time.strftime("%Y-%m-%d %H:%M:%S"),
        }
        self.data["sessions"][-1]["wall_s"] = round(time.perf_counter() - self._began, 1)
        self.write()

    def write(self) -> None:
        from torch_sfa.io import atomic_path

        with atomic_path(self.path) as tmp:
            tmp.write_text(json.dumps(self.data, indent=1) + "\n")


def _init_ray(address: str | None, cpus: int | None) -> Any:
    import ray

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
    record: StudyRecord | None = None,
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
    ray = _init_ray(address, cpus)
    try:
        resources = ray.cluster_resources()
        total_cpus = int(resources.get("CPU", 1))
        has_gpu = resources.get("GPU", 0) >= 1
        # a task fits on one node: a step wanting more cores than the largest node has is
        # given that node's cores (and shares them)
        node_cpus = max(
            (n["Resources"].get("CPU", 0) for n in ray.nodes() if n.get("Alive")), default=1
        )
        task = ray.remote(run_step)
        refs: dict[str, Any] = {}
        for step in todo:
            gpu = has_gpu and step.gpu
            needed = [refs[n] for n in step.needs if n in refs]
            cpus = int(min(step.cpus, node_cpus))
            refs[step.key] = task.options(
                num_cpus=cpus, num_gpus=1 if gpu else 0, name=step.key, max_retries=0
            ).remote(step, str(cwd), str(log_dir), gpu, cpus, *needed)
        if record is not None:
            record.start(total_cpus, sum(1 for n in ray.nodes() if n.get("Alive")))
        by_ref = {ref: key for key, ref in refs.items()}
        remaining = {s.key: s for s in todo}
        results: dict[str, StepResult] = {}
        began = time.perf_counter()
        pending = list(refs.values())
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            result: StepResult = ray.get(ready[0])
            key = by_ref[ready[0]]
            results[key] = result
            del remaining[key]
            if record is not None:
                record.add(result)
            left = makespan(list(remaining.values()), total_cpus)
            progress = (
                f"[{len(results)}/{len(todo)} done, {_duration(time.perf_counter() - began)} "
                f"so far, about {_duration(left)} left]"
            )
            if result.status == "ok":
                report(f"{progress} ok: {key} ({_duration(result.seconds)} on {result.node})")
            elif result.status == "failed":
                code = result.returncode or 0
                how = f"killed by {signal.Signals(-code).name}" if code < 0 else f"exit {code}"
                report(
                    f"{progress} FAILED: {key} ({how}); its output: "
                    f"{result.log}\n    rerun it with: {result.command}"
                )
            else:
                report(f"{progress} not run: {key} ({result.command})")
        return [results[s.key] for s in todo]
    finally:
        ray.shutdown()

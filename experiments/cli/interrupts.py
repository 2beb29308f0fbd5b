"""Ctrl-C, SIGTERM and SIGHUP in the commands: one line on stderr, exit 130, 143 or 129 (no
OpenGL: one line, 1; a closed output pipe: quietly, 1).

``python -m experiments.<command>`` imports this package before the command's module, and
the package's ``__init__`` calls :func:`install` then, before any heavy import or worker
start: a signal while the command starts ends it with one line. Each command's ``__main__``
block runs through :func:`run_command`, under which Ctrl-C raises KeyboardInterrupt and
SIGTERM :class:`Terminated` in the main thread, each turned into one line naming the
command. What a command writes goes through atomic writes, so an interrupted
one leaves its earlier output or none; the exit runs Python's normal clean-up (the
multiprocessing scratch folders included). A training handles both signals itself while it
trains: it saves a checkpoint and exits 75 (``experiments.train``).
"""

from __future__ import annotations

import os
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = ["Terminated", "install", "run_command"]


class Terminated(BaseException):  # noqa: N818  (like KeyboardInterrupt, not an Error)
    """The process got SIGTERM or SIGHUP (raised where the main thread was); ``signum``
    says which."""

    def __init__(self, signum: int = signal.SIGTERM) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def _terminate(signum: int, frame: Any) -> None:
    raise Terminated(signum)


def _starting_command() -> str:
    """The command being started: its module's path is argv[0] once runpy has found it."""
    script = Path(sys.argv[0]) if sys.argv else Path()
    return f"python -m experiments.{script.stem}" if script.suffix == ".py" else "experiments"


def _stop_while_starting(signum: int, frame: Any) -> None:
    """Only imports have run: nothing to clean up, and an exception could be swallowed by a
    library's import-time ``except``, so the process ends here."""
    name = "Ctrl-C" if signum == signal.SIGINT else signal.Signals(signum).name
    print(f"{_starting_command()}: stopped by {name} while starting", file=sys.stderr)
    sys.stderr.flush()
    os._exit(130 if signum == signal.SIGINT else 143)


def install() -> None:
    """Until :func:`run_command` takes over, Ctrl-C and SIGTERM end the process with one line
    (where nothing else handles them yet)."""
    if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
        signal.signal(signal.SIGTERM, _stop_while_starting)
    if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
        signal.signal(signal.SIGINT, _stop_while_starting)


def run_command(main: Callable[[list[str]], Any], prog: str) -> None:
    """``main(sys.argv[1:])``; Ctrl-C exits 130 and SIGTERM 143, each with one line."""
    for signum, handler in (
        (signal.SIGINT, signal.default_int_handler),
        (signal.SIGTERM, _terminate),
        (signal.SIGHUP, _terminate),  # the terminal closed: as SIGTERM
    ):
        if signal.getsignal(signum) in (
            _stop_while_starting,
            signal.SIG_DFL,
            signal.default_int_handler,
        ):
            signal.signal(signum, handler)
    try:
        main(sys.argv[1:])
    except KeyboardInterrupt:
        print(f"{prog}: interrupted (Ctrl-C); nothing more was written", file=sys.stderr)
        sys.exit(130)
    except Terminated as stop:
        name = signal.Signals(stop.signum).name
        print(f"{prog}: stopped by {name}; nothing more was written", file=sys.stderr)
        sys.exit(128 + stop.signum)
    except BrokenPipeError:  # `| head` closed the output: nothing left to say
        try:  # Python would otherwise fail again flushing stdout at exit
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        except (OSError, ValueError):  # stdout is not a file descriptor (captured)
            pass
        sys.exit(1)
    except Exception as err:
        from envs import OpenGLUnavailableError  # plain data until an environment is made

        if not isinstance(err, OpenGLUnavailableError):
            raise
        print(f"{prog}: {err}", file=sys.stderr)
        sys.exit(1)

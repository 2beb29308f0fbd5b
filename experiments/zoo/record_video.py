"""``rl_zoo3.record_video`` with this project's environments registered.

The zoo's ``record_video`` has no ``--gym-packages``; this runs it after ``import envs``, with
the same arguments::

    python -m experiments.zoo.record_video --algo ppo --env MiniWorld-StarMazeArm-v0 -f logs/ -n 200
"""

from __future__ import annotations

import importlib.util
import runpy
import sys

import envs  # noqa: F401  (registers the MiniWorld ids)


def main() -> None:
    """Run ``rl_zoo3.record_video`` on this process's command line."""
    if importlib.util.find_spec("rl_zoo3") is None:
        sys.exit(
            "python -m experiments.zoo.record_video: the RL Zoo is not installed; "
            "pip install '.[zoo]' (or 'torch-sfa[zoo]')"
        )
    runpy.run_module("rl_zoo3.record_video", run_name="__main__", alter_sys=True)


if __name__ == "__main__":
    main()

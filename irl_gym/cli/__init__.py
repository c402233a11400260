"""The ``irl-gym`` command line: record demonstrations, inspect datasets, learn rewards, train and evaluate agents,
and run the highway main job.

Each command is a thin layer over the library: it parses and validates options, then calls one library function.
Run ``irl-gym COMMAND --help`` for the options of each. The commands live in :mod:`irl_gym.cli.data` (record,
inspect, metrics, bc), :mod:`irl_gym.cli.learning` (learn), :mod:`irl_gym.cli.imitating` (imitate; learn --algo airl / preferences), :mod:`irl_gym.cli.training` (train, evaluate) and
:mod:`irl_gym.cli.pipeline` (run).
"""

from __future__ import annotations

import os
import sys

import typer

from irl_gym.cli import data, imitating, learning, pipeline, training  # noqa: F401  (registers the commands)
from irl_gym.cli.common import app

USER_ERRORS = (FileNotFoundError, NotADirectoryError, IsADirectoryError, PermissionError, ValueError)
"""Errors that come from what the user asked for (a wrong path, a bad reward file or env config, a dataset of
another env): one line and exit code 2 instead of a traceback, unless ``--debug`` or ``IRL_GYM_DEBUG=1``."""


def debug_enabled() -> bool:
    """Whether tracebacks are shown (``--debug`` or ``IRL_GYM_DEBUG=1``)."""
    return os.environ.get("IRL_GYM_DEBUG", "") not in ("", "0")


@app.callback()
def _options(debug: bool = typer.Option(False, "--debug", help="Show the full traceback of an error (also IRL_GYM_DEBUG=1).")):
    """Inverse reinforcement learning for Gymnasium: record demos, learn rewards, train agents on them."""
    if debug:
        os.environ["IRL_GYM_DEBUG"] = "1"


def main() -> None:
    """The ``irl-gym`` entry point: the Typer app, with user errors as one line and exit code 2."""
    try:
        app()  # usage errors: Typer's own message, exit code 2
    except USER_ERRORS as e:
        if debug_enabled():
            raise
        msg = " ".join(str(e).split()) or type(e).__name__
        print(f"irl-gym: error: {msg} (--debug shows the traceback)", file=sys.stderr)
        sys.exit(2)


if __name__ == "__main__":  # pragma: no cover
    main()

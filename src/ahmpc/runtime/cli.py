"""Arguments, config and errors of a stage CLI: :func:`parser`, :func:`load`, :func:`start`,
:func:`cli` (user errors end in one line on stderr naming the file and key, exit status 2;
a failure of the jobs or the file system in one line, exit status 1; an interrupt exits
128 + signal) and :class:`InputError`, raised by the input checks of
``ahmpc.stages.inputs``."""

from __future__ import annotations

import argparse
import signal
import sys
from typing import Any, Callable

from ahmpc.config import PARAMS_FILE, SYSTEMS, Config, load_config
from ahmpc.errors import StageFailure, UserError
from ahmpc.supervise import stop_with_parent


class InputError(UserError):
    """A missing or malformed input of a stage (test set, value function, model); the message
    names the file and, where one is at fault, the field."""


def parser(description: str, systems: str | None = None) -> argparse.ArgumentParser:
    """Common stage arguments; ``systems="one"`` adds ``--system``, ``"many"`` adds ``--systems``."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--params", default=PARAMS_FILE, help=f"params file (default: {PARAMS_FILE})")
    p.add_argument("--root", default=".", help="project root holding data/ and reports/")
    if systems == "one":
        p.add_argument("--system", required=True, choices=list(SYSTEMS))
    elif systems == "many":
        p.add_argument("--systems", nargs="+", default=list(SYSTEMS), choices=list(SYSTEMS))
    return p


def load(args: argparse.Namespace) -> Config:
    return load_config(args.params)


def start(description: str, systems: str | None, argv: list[str] | None) -> tuple[argparse.Namespace, Config, Any]:
    """A stage's arguments, its checked config and its :class:`~ahmpc.rollout.records.Records`."""
    from ahmpc.rollout.records import Records

    args = parser(description, systems).parse_args(argv)
    return args, load(args), Records(args.root)


def cli(main: Callable[[], Any]) -> None:
    """Run a stage's ``main``: user errors (:class:`ahmpc.errors.UserError`: config, inputs, models,
    compiled libraries) end in one line naming the file and key on stderr with exit status 2, no
    traceback; a failure of the stage's jobs (:class:`ahmpc.errors.StageFailure`) or of its file
    system (``OSError``: a full disk) in one line with exit status 1; an interrupt exits with
    128 + signal. The stage stops as on SIGTERM when its parent dies (``dvc repro`` killed):
    :func:`ahmpc.supervise.stop_with_parent`."""
    stop_with_parent()
    try:
        main()
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    except (StageFailure, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(1) from None
    except KeyboardInterrupt as exc:  # Interrupted, or Ctrl-C outside a pool
        signum = getattr(exc, "signum", signal.SIGINT)
        print(f"interrupted ({signal.Signals(signum).name}): queued jobs cancelled, workers stopped; "
              "finished jobs are kept in *.partial and resumed by a rerun of this stage", file=sys.stderr)
        raise SystemExit(128 + signum) from None

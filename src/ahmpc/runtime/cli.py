"""Arguments, config and errors of a stage CLI: :func:`parser`, :func:`load`, :func:`start`,
:func:`cli` (user errors end in one line on stderr naming the file and key, exit status 2;
a failure of the jobs or the file system in one line, exit status 1; an interrupt exits
128 + signal; under ``dvc repro`` on a fresh clone a stage refuses to start in one line,
:func:`refuse_rerun_on_a_clone`) and :class:`InputError`, raised by the input checks of
``ahmpc.stages.inputs``."""

from __future__ import annotations

import argparse
import os
import signal
import sys
from pathlib import Path
from typing import Any, Callable

from ahmpc.config import PARAMS_FILE, SYSTEMS, Config, load_config
from ahmpc.errors import StageFailure, UserError
from ahmpc.supervise import STOP_SIGNALS, stop_with_parent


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


RERUN_STUDY = "AHMPC_RERUN_STUDY"  # set to 1 (as `make study` does): run even where outputs are missing


def refuse_rerun_on_a_clone() -> None:
    """Under ``dvc repro`` (``DVC_STAGE``, ``DVC_ROOT``): stop with one line if ``dvc.lock`` records
    an output of this stage that the project has neither in the workspace nor in the DVC cache.

    Every output is in git, so that is a clone missing a committed output (deleted, or of a
    ``dvc.lock`` from elsewhere): dvc would rerun the stage and everything after it (hours) where
    the user most likely wanted the committed results. ``git checkout`` restores a committed
    output; ``make study`` (which sets :data:`RERUN_STUDY`) reruns the stage.
    """
    stage, root = os.environ.get("DVC_STAGE"), os.environ.get("DVC_ROOT")
    if not stage or not root or os.environ.get(RERUN_STUDY) == "1" or not (Path(root) / "dvc.lock").is_file():
        return
    import yaml

    lock = yaml.safe_load((Path(root) / "dvc.lock").read_text()) or {}
    for out in ((lock.get("stages") or {}).get(stage) or {}).get("outs") or []:
        path, md5 = Path(root) / str(out.get("path")), str(out.get("md5") or "")
        present = path.is_file() or (path.is_dir() and any(path.iterdir()))
        cached = md5 and (Path(root) / ".dvc" / "cache" / "files" / "md5" / md5[:2] / md5[2:]).exists()
        if md5 and not present and not cached:
            raise UserError(f"{path}: recorded in dvc.lock but not in this clone, so `dvc repro` would rerun "
                            f"the study from here (hours); `git checkout` restores a committed output, "
                            f"`make study` reruns the stage")


def cli(main: Callable[[], Any]) -> None:
    """Run a stage's ``main``: user errors (:class:`ahmpc.errors.UserError`: config, inputs, models,
    compiled libraries) end in one line naming the file and key on stderr with exit status 2, no
    traceback; a failure of the stage's jobs (:class:`ahmpc.errors.StageFailure`) or of its file
    system (``OSError``: a full disk) in one line with exit status 1; an interrupt exits with
    128 + signal. The stage stops as on SIGTERM when its parent dies (``dvc repro`` killed):
    :func:`ahmpc.supervise.stop_with_parent`. Under ``dvc repro`` on a fresh clone, the stage
    refuses to start (:func:`refuse_rerun_on_a_clone`)."""
    stop_with_parent()
    try:
        refuse_rerun_on_a_clone()
        main()
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    except (StageFailure, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        raise SystemExit(1) from None
    except KeyboardInterrupt as exc:  # Interrupted, or Ctrl-C outside a pool
        signum = getattr(exc, "signum", signal.SIGINT)
        # the stop has begun: a wrapper repeating the signal to the group (ahmpc.supervise.run_group)
        # ends the process at once, silently, instead of raising again in the interpreter's shutdown
        for s in STOP_SIGNALS:
            signal.signal(s, signal.SIG_DFL)
        print(f"interrupted ({signal.Signals(signum).name}): queued jobs cancelled, workers stopped; "
              "finished jobs are kept in *.partial and resumed by a rerun of this stage", file=sys.stderr)
        raise SystemExit(128 + signum) from None

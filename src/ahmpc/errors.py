"""The errors a stage ends with in one line: :class:`UserError` (the user's to fix, not bugs)
and :class:`StageFailure` (jobs that failed or a file system that did).

A bad params file (:class:`ahmpc.config.ConfigError`), a missing record (:class:`MissingInput`),
a missing or malformed stored input (:class:`ahmpc.runtime.cli.InputError`), a model file that cannot serve
(:class:`ahmpc.agents.sac.ModelFileError`) and a compiled library that cannot be built or
loaded (:class:`ahmpc.mpc.compiled.CompileError`) all derive from :class:`UserError`; every
command-line entry point (:func:`ahmpc.runtime.cli.cli`) prints one as a single line naming
the file or key, without a traceback, and exits with status 2; a :class:`StageFailure` with
status 1.
"""


class UserError(Exception):
    """Something the user fixes (a file, a key, a missing tool); the message says what and how."""


class MissingInput(UserError, FileNotFoundError):
    """A file a stage reads is not there (a stage before it has not run); the message names the
    file and the stage that writes it."""


class StageFailure(Exception):
    """A stage stopped by a failure that is not a bad input: a job's exception, a worker that
    died, an error of the stage process while jobs ran (a full disk). The pool has cancelled
    the queued jobs, stopped the workers and kept the finished ones; the command-line entry
    point prints the message as one line and exits with status 1."""

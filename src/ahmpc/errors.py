"""The one base class of errors that are the user's to fix, not bugs.

A bad params file (:class:`ahmpc.config.ConfigError`), a missing or malformed stored input
(:class:`ahmpc.runtime.cli.InputError`), a model file that cannot serve
(:class:`ahmpc.agents.sac.ModelFileError`) and a compiled library that cannot be built or
loaded (:class:`ahmpc.mpc.compiled.CompileError`) all derive from :class:`UserError`; every
command-line entry point (:func:`ahmpc.runtime.cli.cli`) prints one as a single line naming
the file or key, without a traceback, and exits with status 2.
"""


class UserError(Exception):
    """Something the user fixes (a file, a key, a missing tool); the message says what and how."""


class MissingInput(UserError, FileNotFoundError):
    """A file a stage reads is not there (a stage before it has not run); the message names the
    file and the stage that writes it."""

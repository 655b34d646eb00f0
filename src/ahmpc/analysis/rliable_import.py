"""``rliable.library`` under pandas 3: the one patch of the project, for the import only.

rliable 1.2.0 (the latest) requires ``arch >= 5.3.1, < 8``: arch 8 removed the
``random_state`` keyword that rliable's bootstraps pass. arch 7.2.0, the latest below 8,
decorates a method with ``pandas.util._decorators.deprecate_kwarg("type", "plot_type")``,
the signature before pandas 3.0, which added a leading warning class (pandas-dev/pandas#61468);
under pandas 3 that raises a TypeError while ``arch`` is imported. The same failure upstream:
thu-ml/tianshou#1289, fixed there by ``pandas < 3`` (thu-ml/tianshou#1290). That pin resolves
here too (pandas 2.3.3 with every other pin of pyproject.toml), but it moves the last digit of
some means (the training curve's), so the study keeps pandas 3.1.2 and this patch:
:func:`import_library` wraps the decorator so that it accepts the old call, imports
``rliable.library`` and restores the decorator. ``tests/test_intervals.py`` checks that the
patch is still needed (``arch`` alone does not import), what it does and that it is undone.
"""

from __future__ import annotations

from collections.abc import Callable
from types import ModuleType


def accepting_pre3_calls(deprecate_kwarg: Callable) -> Callable:
    """``deprecate_kwarg`` of pandas 3 that also takes the pre-3 call ``(old_arg_name,
    new_arg_name, ...)``, with the ``FutureWarning`` pandas 2 used."""

    def wrapped(*args, **kwargs):
        if args and isinstance(args[0], str):  # pre-pandas-3 call: (old_arg_name, new_arg_name, ...)
            args = (FutureWarning, *args)
        return deprecate_kwarg(*args, **kwargs)

    return wrapped


def import_library() -> ModuleType:
    """``rliable.library``, with pandas' ``deprecate_kwarg`` patched while it (and ``arch``) loads."""
    import pandas.util._decorators as decorators

    original = decorators.deprecate_kwarg
    decorators.deprecate_kwarg = accepting_pre3_calls(original)
    try:
        from rliable import library
    finally:
        decorators.deprecate_kwarg = original
    return library

"""The compile cache (:mod:`ahmpc.mpc.compiled`) under faults: missing compiler, failing
compiler, full disk, unwritable folder, truncated or unchecked library, and an MPC whose
library cannot be built (it fails at construction, before any episode). Only a tiny function is compiled (well under a second), so
this runs in CI; nothing of the real NLP is compiled here."""

from __future__ import annotations

import os
import stat
import shutil
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from ahmpc.config import with_solver_options
from ahmpc.mpc import make_mpc
from ahmpc.mpc.compiled import (CompileError, checksum_path, functions_library, load_external, verified)

SYSTEM = "cart_pendulum"
HAS_GCC = shutil.which("gcc") is not None


def _tiny() -> ca.Function:
    x = ca.SX.sym("x", 2)
    return ca.Function("tiny_f", [x], [ca.sin(x[0]) * x[1] + x[0] ** 2])


def _fake_compiler(folder: Path, script: str) -> None:
    """A ``gcc`` on ``PATH`` that runs ``script`` (a POSIX shell body)."""
    folder.mkdir(exist_ok=True)
    gcc = folder / "gcc"
    gcc.write_text("#!/bin/sh\n" + script + "\n")
    gcc.chmod(gcc.stat().st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)


def _assert_user_error(message: str, *parts: str) -> None:
    assert "\n" not in message, message  # one line
    for part in (SYSTEM, "make compile", f"mpc.{SYSTEM}.jit: false", *parts):
        assert part in message, (part, message)
    assert "<system>" not in message


@pytest.fixture
def cache(tmp_path, monkeypatch) -> Path:
    folder = tmp_path / "jit"
    monkeypatch.setenv("AHMPC_JIT_CACHE", str(folder))
    return folder


def test_missing_compiler_names_system_and_remedy(cache, tmp_path, monkeypatch):
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    with pytest.raises(CompileError) as e:
        functions_library([_tiny()], SYSTEM, "t")
    _assert_user_error(str(e.value), "'gcc' was not found", "all horizons")


def test_failing_compiler_is_one_line_with_its_last_message(cache, tmp_path, monkeypatch):
    _fake_compiler(tmp_path / "bin", "echo 'lib.c:12: error: expected ; before }' >&2; exit 1")
    monkeypatch.setenv("PATH", f"{tmp_path / 'bin'}:{os.environ['PATH']}")
    with pytest.raises(CompileError) as e:
        functions_library([_tiny()], SYSTEM, "t")
    _assert_user_error(str(e.value), "gcc failed", "expected ; before }")
    assert not list(cache.glob("*.so")) and not list(cache.glob(".build_*"))  # nothing half-written left


def test_full_disk_is_named_as_such(cache, tmp_path, monkeypatch):
    # what gcc prints when the disk fills while it writes (a truncated .c gives a syntax error instead)
    _fake_compiler(tmp_path / "bin", "echo 'lib.so: No space left on device' >&2; exit 1")
    monkeypatch.setenv("PATH", f"{tmp_path / 'bin'}:{os.environ['PATH']}")
    with pytest.raises(CompileError) as e:
        functions_library([_tiny()], SYSTEM, "t")
    _assert_user_error(str(e.value), "no space left", str(cache))


def test_syntax_error_on_a_full_disk_is_reported_as_full_disk(cache, tmp_path, monkeypatch):
    _fake_compiler(tmp_path / "bin", "echo 'lib.c:99: error: unterminated comment' >&2; exit 1")
    monkeypatch.setenv("PATH", f"{tmp_path / 'bin'}:{os.environ['PATH']}")
    usage = shutil.disk_usage(tmp_path)
    monkeypatch.setattr(shutil, "disk_usage", lambda p: usage._replace(free=1024))
    with pytest.raises(CompileError) as e:
        functions_library([_tiny()], SYSTEM, "t")
    _assert_user_error(str(e.value), "no space left")


def test_unwritable_cache_folder(cache, tmp_path, monkeypatch):
    if os.geteuid() == 0:  # root writes into a read-only folder anyway: make the write fail instead
        def refuse(*args, **kwargs):
            raise PermissionError(13, "Permission denied")
        monkeypatch.setattr("tempfile.mkdtemp", refuse)
    else:
        cache.mkdir()
        cache.chmod(0o500)
    try:
        with pytest.raises(CompileError) as e:
            functions_library([_tiny()], SYSTEM, "t")
    finally:
        if cache.exists():
            cache.chmod(0o700)
    _assert_user_error(str(e.value), "cannot write the compile cache", "Permission denied", "AHMPC_JIT_CACHE")


@pytest.mark.skipif(not HAS_GCC, reason="needs gcc")
def test_library_is_checked_and_a_bad_one_rebuilt(cache):
    f = _tiny()
    library = functions_library([f], SYSTEM, "t")
    assert verified(library)
    digest = checksum_path(library).read_text().strip()
    good = library.read_bytes()
    mtime = library.stat().st_mtime_ns
    assert functions_library([f], SYSTEM, "t") == library and library.stat().st_mtime_ns == mtime  # a hit

    library.write_bytes(good[: len(good) // 3])  # truncated: dlopen of this would die with SIGBUS
    assert not verified(library)
    with pytest.warns(UserWarning, match="rebuilding"):
        assert functions_library([f], SYSTEM, "t") == library
    assert verified(library) and checksum_path(library).read_text().strip() == digest

    checksum_path(library).unlink()  # an entry without checksum is not trusted either
    with pytest.warns(UserWarning, match="rebuilding"):
        functions_library([f], SYSTEM, "t")
    assert verified(library)

    x = np.array([0.3, -1.2])
    assert float(load_external("tiny_f", library, SYSTEM)(x)) == pytest.approx(float(f(x)), rel=1e-15)
    library.write_bytes(b"garbage")
    with pytest.raises(CompileError, match=SYSTEM):  # never dlopen an unverified file
        load_external("tiny_f", library, SYSTEM)


def test_make_mpc_fails_at_once_without_compiler_and_cache(cfg, cache, tmp_path, monkeypatch):
    """No compiler and an empty cache: the error comes from ``make_mpc``, before any episode."""
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    with pytest.raises(CompileError) as e:
        make_mpc(with_solver_options(cfg, [SYSTEM], jit=True, fallback="ipopt"), SYSTEM)
    _assert_user_error(str(e.value), "all horizons", "'gcc' was not found")
    make_mpc(cfg, SYSTEM)  # jit: false needs nothing

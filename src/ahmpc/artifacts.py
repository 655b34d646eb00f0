"""Model files that load without executing code: safetensors tensors plus one JSON header.

Every model the study saves (a SAC actor and its training state, :mod:`ahmpc.agents.sac`; the
supervised horizon predictor, :mod:`ahmpc.agents.baselines`) is a safetensors file: named
arrays and a string metadata map, read by the ``safetensors`` library, which parses a JSON
header and copies raw bytes and never unpickles. The map has one key, ``ahmpc``, whose value is
a JSON document with the ``kind`` of model, the format ``version`` and whatever the reader
needs to rebuild the model around the arrays (network sizes, features, grids). Value functions
are plain JSON (:mod:`ahmpc.value_function`).

A file that is missing, not safetensors (a pickle, a zip, garbage), of another kind or version
is refused with one :class:`ArtifactError` line naming the file. :func:`write_tensors` is
deterministic (safetensors orders the arrays by dtype and name; the header is written with
sorted keys), so identical models give identical bytes and DVC hashes change only with the
model; the file appears atomically.

Nested state that is not one flat map of arrays (optimiser state, flax train states) goes
through :func:`flatten` and :func:`unflatten`: the arrays to the tensor map, the rest (numbers,
strings, the nesting of dicts, lists and tuples) to a JSON skeleton in the header.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from ahmpc.errors import UserError

HEADER_KEY = "ahmpc"  # the one key of the safetensors metadata map


class ArtifactError(UserError, ValueError):
    """A model file that cannot be read as what the caller expects; the message names the file."""


def write_tensors(path: str | Path, tensors: dict[str, np.ndarray], header: dict[str, Any]) -> Path:
    """Write ``tensors`` and ``header`` (JSON-serialisable, with ``kind`` and ``version``) to ``path``."""
    from safetensors.numpy import save

    if "kind" not in header or "version" not in header:
        raise ValueError(f"header needs 'kind' and 'version', got keys {sorted(header)}")
    arrays = {name: np.ascontiguousarray(a) for name, a in tensors.items()}
    blob = save(arrays, metadata={HEADER_KEY: json.dumps(header, sort_keys=True, allow_nan=False)})
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(blob)
    os.replace(tmp, path)
    return path


def read_tensors(path: str | Path, kind: str, version: int) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The arrays and header of a file :func:`write_tensors` wrote with ``kind`` and ``version``."""
    from safetensors import SafetensorError, safe_open

    path = Path(path)
    if not path.is_file():
        raise ArtifactError(f"{path}: no such {kind} file")
    try:
        with safe_open(path, framework="np") as f:
            meta = f.metadata() or {}
            tensors = {name: f.get_tensor(name) for name in f.keys()}
    except (SafetensorError, OSError, ValueError, TypeError) as exc:
        raise ArtifactError(f"{path}: not a {kind} file (not safetensors: {_first_line(exc)})") from None
    try:
        header = json.loads(meta[HEADER_KEY])
    except (KeyError, ValueError):
        raise ArtifactError(f"{path}: a safetensors file, but not one of ahmpc (no '{HEADER_KEY}' header); "
                            f"expected a {kind} file") from None
    if not isinstance(header, dict) or header.get("kind") != kind:
        got = header.get("kind") if isinstance(header, dict) else header
        raise ArtifactError(f"{path}: a {got!r} file, expected a {kind} file")
    if header.get("version") != version:
        raise ArtifactError(f"{path}: {kind} file of format version {header.get('version')!r}, "
                            f"this code reads version {version}; rerun the stage that writes it")
    return tensors, header


def _first_line(exc: Exception) -> str:
    return (str(exc).strip().splitlines() or [type(exc).__name__])[0]


# ------------------------------------------------------------------ nested state <-> flat arrays
def flatten(tree: Any, prefix: str, tensors: dict[str, np.ndarray]) -> Any:
    """The JSON skeleton of ``tree``; its array leaves go to ``tensors`` under ``prefix/...``.

    ``tree`` nests dicts (keys ``str`` or ``int``, written sorted), lists and tuples; a leaf is an array
    (anything ``np.asarray`` turns into a numeric array: numpy, torch on the CPU, JAX) or a
    JSON scalar (``None``, bool, int, float, str).
    """
    if isinstance(tree, dict):
        items = sorted(tree.items(), key=lambda kv: (isinstance(kv[0], str), kv[0]))  # one order for equal dicts
        return {"dict": [[k, flatten(v, f"{prefix}/{k}", tensors)] for k, v in items]}
    if isinstance(tree, (list, tuple)):
        items = [flatten(v, f"{prefix}/{i}", tensors) for i, v in enumerate(tree)]
        return {"tuple" if isinstance(tree, tuple) else "list": items}
    if tree is None or isinstance(tree, (bool, int, float, str)):
        return {"value": tree}
    array = np.asarray(tree.detach().cpu() if hasattr(tree, "detach") else tree)
    if array.dtype == object:
        raise TypeError(f"{prefix}: cannot store a leaf of type {type(tree).__name__}")
    tensors[prefix] = array
    return {"tensor": prefix}


def unflatten(skeleton: Any, tensors: dict[str, np.ndarray], leaf=lambda a: a) -> Any:
    """Inverse of :func:`flatten`; every array passes through ``leaf`` (e.g. ``torch.from_numpy``)."""
    if "dict" in skeleton:
        return {k: unflatten(v, tensors, leaf) for k, v in skeleton["dict"]}
    if "list" in skeleton:
        return [unflatten(v, tensors, leaf) for v in skeleton["list"]]
    if "tuple" in skeleton:
        return tuple(unflatten(v, tensors, leaf) for v in skeleton["tuple"])
    if "value" in skeleton:
        return skeleton["value"]
    return leaf(tensors[skeleton["tensor"]])

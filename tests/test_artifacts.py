"""Model files (:mod:`ahmpc.artifacts`): what is written is read back exactly, identical content
gives identical bytes in separate processes, and anything else is refused in one line naming
the file. The models' own round trips: ``tests/test_sac_backends.py`` (SAC),
``tests/test_baselines.py`` (supervised predictor)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from safetensors.numpy import save_file

from ahmpc.artifacts import ArtifactError, flatten, read_tensors, unflatten, write_tensors

KIND = "test model"

# a nested state of the shapes the savers meet: int keys (torch optimiser state), tuples
# (betas), scalars, None, 0-d and 2-d arrays of several dtypes
STATE = {"state": {0: {"step": np.float32(3.0), "exp_avg": np.arange(6, dtype=np.float32).reshape(2, 3)},
                   1: {"step": np.float32(3.0), "exp_avg": np.ones(2)}},
         "param_groups": [{"lr": 3e-4, "betas": (0.9, 0.999), "amsgrad": False, "foreach": None, "params": [0, 1]}],
         "keys": np.array([0, 42], dtype=np.uint32), "name": "adam"}

WRITE = """
import sys
import numpy as np
from ahmpc.artifacts import flatten, write_tensors
tensors = {"b/w": np.linspace(0, 1, 12, dtype=np.float32).reshape(3, 4), "a": np.arange(5), "c": np.float64(2.5)}
skeleton = flatten({"z": 1, "a": {"y": np.ones(2), "x": (1, 2)}}, "s", tensors)
write_tensors(sys.argv[1], tensors, {"kind": "test model", "version": 1, "skeleton": skeleton, "zeta": 0, "alpha": [1]})
"""


def _assert_same(a, b):
    if isinstance(a, dict):
        assert set(a) == set(b)
        for k in a:
            _assert_same(a[k], b[k])
    elif isinstance(a, (list, tuple)):
        assert type(a) is type(b) and len(a) == len(b)
        for x, y in zip(a, b):
            _assert_same(x, y)
    elif isinstance(a, (np.ndarray, np.generic)):
        assert isinstance(b, np.ndarray) and b.dtype == np.asarray(a).dtype
        np.testing.assert_array_equal(b, a)
    else:
        assert type(a) is type(b) and a == b


def test_nested_state_round_trips_exactly(tmp_path):
    tensors = {}
    skeleton = flatten(STATE, "opt", tensors)
    assert all(isinstance(v, np.ndarray) for v in tensors.values()) and len(tensors) == 5
    path = write_tensors(tmp_path / "m.safetensors", tensors, {"kind": KIND, "version": 1, "opt": skeleton})
    read, header = read_tensors(path, KIND, 1)
    _assert_same(STATE, unflatten(header["opt"], read))
    assert sorted(read) == sorted(tensors)


def test_equal_content_gives_equal_bytes_across_processes(tmp_path):
    paths = [tmp_path / f"{i}.safetensors" for i in range(2)]
    for p in paths:
        subprocess.run([sys.executable, "-c", WRITE, str(p)], check=True)
    assert paths[0].read_bytes() == paths[1].read_bytes()
    assert not list(tmp_path.glob("*.tmp"))
    # dicts with the same items in another order are one file too (keys sorted on write)
    a, b = {}, {}
    sa = flatten({"x": np.ones(2), "y": 1}, "s", a)
    sb = flatten({"y": 1, "x": np.ones(2)}, "s", b)
    pa = write_tensors(tmp_path / "a.safetensors", a, {"kind": KIND, "version": 1, "s": sa})
    pb = write_tensors(tmp_path / "b.safetensors", b, {"version": 1, "s": sb, "kind": KIND})
    assert pa.read_bytes() == pb.read_bytes()


def test_other_files_are_refused_in_one_line(tmp_path):
    good = write_tensors(tmp_path / "good.safetensors", {"a": np.zeros(2)}, {"kind": KIND, "version": 1})
    plain = tmp_path / "plain.safetensors"  # a safetensors file of someone else (no ahmpc header)
    save_file({"a": np.zeros(2)}, plain)
    truncated = tmp_path / "truncated.safetensors"
    truncated.write_bytes(good.read_bytes()[:-4])
    empty = tmp_path / "empty.safetensors"
    empty.write_bytes(b"")
    cases = [(tmp_path / "missing.safetensors", KIND, 1, "no such test model file"),
             (plain, KIND, 1, "not one of ahmpc"),
             (truncated, KIND, 1, "not safetensors"),
             (empty, KIND, 1, "not safetensors"),
             (good, "SAC policy", 1, "a 'test model' file, expected a SAC policy file"),
             (good, KIND, 2, "format version 1, this code reads version 2")]
    for path, kind, version, why in cases:
        with pytest.raises(ArtifactError) as err:
            read_tensors(path, kind, version)
        msg = str(err.value)
        assert msg.startswith(f"{path}: ") and why in msg and "\n" not in msg, msg


def test_header_must_name_kind_and_version_and_be_strict_json(tmp_path):
    with pytest.raises(ValueError, match="'kind' and 'version'"):
        write_tensors(tmp_path / "x.safetensors", {}, {"kind": KIND})
    with pytest.raises(ValueError):  # NaN is not JSON
        write_tensors(tmp_path / "x.safetensors", {}, {"kind": KIND, "version": 1, "c": float("nan")})
    assert not (tmp_path / "x.safetensors").exists()
    with pytest.raises(TypeError, match="s/f: cannot store a leaf of type"):
        flatten({"f": object()}, "s", {})
    json.dumps(flatten(STATE, "opt", {}))  # the skeleton itself is JSON


def test_value_function_round_trips_and_a_pickle_under_its_name_is_refused(tmp_path):
    """Value functions are JSON: the same V after a round trip, the same bytes for the same V, and
    a pickle (with code planted in it) or garbage named value_function.json is refused in one
    line by the stages' check, nothing of it run."""
    import pickle
    from pathlib import Path

    from ahmpc.config import load_config
    from ahmpc.runtime.cli import InputError
    from ahmpc.stages.inputs import check_value_function
    from ahmpc.systems import make_model
    from ahmpc.value_function import QuadraticValueFunction

    cfg = load_config(Path(__file__).resolve().parents[1] / "params.yaml")
    nz = make_model(cfg, "cart_pendulum").nz
    B = np.random.default_rng(3).normal(size=(nz, nz))
    vf = QuadraticValueFunction(P=B @ B.T, q=np.arange(nz, dtype=float), c=0.5)
    a, b = tmp_path / "a" / "value_function.json", tmp_path / "b" / "value_function.json"
    vf.save(a)
    QuadraticValueFunction.load(a).save(b)
    assert a.read_bytes() == b.read_bytes()
    z = np.random.default_rng(4).normal(size=(20, nz))
    np.testing.assert_array_equal(QuadraticValueFunction.load(a)(z), vf(z))
    check_value_function(cfg, "cart_pendulum", a, "collect_fixed_horizon")

    marker = tmp_path / "ran.txt"

    class Planted:
        def __reduce__(self):
            return (Path.write_text, (marker, "code from the file ran"))

    for content in (pickle.dumps({"P": Planted()}), b"\x80\x04garbage"):
        a.write_bytes(content)
        with pytest.raises(InputError) as err:
            check_value_function(cfg, "cart_pendulum", a, "collect_fixed_horizon")
        assert str(err.value).startswith(f"{a}: not a value function") and "\n" not in str(err.value)
    assert not marker.exists()

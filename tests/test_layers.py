"""The package is layered in pipeline order: a module imports only from its own layer or an
earlier one (plants before the MPC, the closed loop before training and analysis, the stage
runtime and the stages last), so an edit to a later layer never changes an earlier stage.

Imports are read from the code (every ``import`` statement, also those inside functions).
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"

# earliest first; a module belongs to the longest prefix listed here
LAYERS = [
    ["ahmpc", "ahmpc.registration", "ahmpc.errors", "ahmpc.config", "ahmpc.seeding"],
    ["ahmpc.systems", "ahmpc.logging"],
    ["ahmpc.value_function", "ahmpc.envs"],  # the plants: no MPC
    ["ahmpc.mpc"],
    ["ahmpc.envs.horizon"],  # plant + MPC
    ["ahmpc.agents"],
    ["ahmpc.rollout"],
    ["ahmpc.collect", "ahmpc.train"],
    ["ahmpc.analysis"],
    ["ahmpc.runtime"],
    ["ahmpc.stages", "ahmpc.tools"],
]


def layer_of(module: str) -> int:
    best, layer = "", None
    for i, prefixes in enumerate(LAYERS):
        for prefix in prefixes:
            if (module == prefix or module.startswith(prefix + ".")) and len(prefix) > len(best):
                best, layer = prefix, i
    assert layer is not None, f"{module} is in no layer of tests/test_layers.py"
    return layer


def module_name(path: Path) -> str:
    parts = path.relative_to(SRC).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports(path: Path) -> set[str]:
    """The ahmpc modules ``path`` imports (``from pkg import name`` counts as ``pkg.name``
    where that is a module, else as ``pkg``)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.split(".")[0] == "ahmpc"}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").split(".")[0] == "ahmpc":
            for alias in node.names:
                sub = f"{node.module}.{alias.name}"
                base = SRC.joinpath(*sub.split("."))
                out.add(sub if base.with_suffix(".py").is_file() or (base / "__init__.py").is_file() else node.module)
    return out


def upward_imports() -> list[str]:
    found = []
    for path in sorted(SRC.rglob("*.py")):
        module = module_name(path)
        for imported in sorted(imports(path)):
            if layer_of(imported) > layer_of(module):
                found.append(f"{module} imports {imported}")
    return found


def test_layer_of_known_answers():
    assert layer_of("ahmpc.envs.plant") < layer_of("ahmpc.mpc.controller") < layer_of("ahmpc.envs.horizon")
    assert layer_of("ahmpc.rollout.records") < layer_of("ahmpc.analysis.metrics") < layer_of("ahmpc.runtime.pool")
    assert layer_of("ahmpc") == layer_of("ahmpc.config") == 0


def test_imports_reads_submodules_and_names(tmp_path):
    src = tmp_path / "m.py"
    src.write_text("from ahmpc.rollout import records\nfrom ahmpc.config import Config\n"
                   "def f():\n    import ahmpc.mpc.ocp\n")
    assert imports(src) == {"ahmpc.rollout.records", "ahmpc.config", "ahmpc.mpc.ocp"}


def test_no_module_imports_from_a_later_layer():
    assert not upward_imports(), "\n".join(upward_imports())


def test_a_plant_runs_without_the_mpc_loaded():
    code = ("import sys; from ahmpc.envs import make_plant; env = make_plant(None, 'cart_pendulum'); env.reset(seed=0); "
            "print(sorted(m for m in sys.modules if m.startswith(('ahmpc.mpc', 'ahmpc.value_function', 'ahmpc.envs.horizon'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=SRC.parent).stdout.strip()
    assert out == "[]"

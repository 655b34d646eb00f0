"""``dvc.yaml`` lists every source file a stage runs: the import closure of its module inside
``ahmpc``, and of every Python file outside ``src/`` it lists (the notebooks it executes).

The closure is computed from the code (every ``import`` statement, also those inside
functions, and the ``__init__`` of every package on the way), so a module added or
imported later is caught without editing this test. A dep that is a folder covers every
file below it.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"


def module_file(name: str) -> Path | None:
    """Source file of module ``name`` under ``src/`` (``None`` if it is not an ahmpc module)."""
    base = SRC.joinpath(*name.split("."))
    for candidate in (base.with_suffix(".py"), base / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def _package_inits(name: str) -> list[Path]:
    """``__init__.py`` of every package that importing ``name`` runs."""
    parts = name.split(".")
    files = [SRC.joinpath(*parts[:i], "__init__.py") for i in range(1, len(parts) + 1)]
    return [f for f in files if f.is_file()]


def imported_modules(path: Path, name: str) -> set[str]:
    """ahmpc modules named by the import statements of ``path`` (module ``name``)."""
    is_package = path.name == "__init__.py"
    package = name if is_package else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = package.split(".")
                base = ".".join(anchor[: len(anchor) - node.level + 1] + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            found.add(base)
            found |= {f"{base}.{alias.name}" for alias in node.names}  # `from pkg import submodule`
    return {m for m in found if m.split(".")[0] == "ahmpc" and module_file(m) is not None}


def import_closure(module: str) -> set[Path]:
    """Every source file of ``ahmpc`` that running ``python -m module`` can import."""
    seen: set[str] = set()
    files: set[Path] = set()
    todo = [module]
    while todo:
        name = todo.pop()
        if name in seen:
            continue
        seen.add(name)
        path = module_file(name)
        files.add(path)
        files.update(_package_inits(name))
        parts = name.split(".")
        todo += [".".join(parts[:i]) for i in range(1, len(parts))  # their packages' imports run too
                 if module_file(".".join(parts[:i])) is not None]
        todo += sorted(imported_modules(path, name))
    return files


def stage_closure(module: str, deps: list[str]) -> set[Path]:
    """The source files a stage runs: the import closure of its module and of the ahmpc modules
    every Python file among its deps outside ``src/`` imports (``notebooks/*.py``, executed in
    their own kernels by the stage ``notebooks``)."""
    files = import_closure(module)
    for dep in deps:
        path = ROOT / dep
        if dep.endswith(".py") and not dep.startswith("src/") and path.is_file():
            for name in sorted(imported_modules(path, "__main__")):
                files |= import_closure(name)
    return files


def stage_modules() -> dict[str, tuple[str, list[str]]]:
    """Stage name -> (module its ``cmd`` runs, its deps) for every stage of ``dvc.yaml``."""
    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    out = {}
    for name, stage in stages.items():
        match = re.search(r"python -m ([\w.]+)", stage["cmd"])
        assert match, f"dvc.yaml: stage {name!r} does not run `python -m <module>`"
        out[name] = (match.group(1), [str(d) if isinstance(d, str) else next(iter(d)) for d in stage.get("deps", [])])
    return out


def uncovered(files: set[Path], deps: list[str]) -> list[str]:
    """Files of ``files`` (relative to the project) that no dep equals or contains."""
    rel = sorted(str(f.relative_to(ROOT)) for f in files)
    covers = [d.rstrip("/") for d in deps]
    return [f for f in rel if not any(f == d or f.startswith(d + "/") for d in covers)]


def test_closure_follows_imports_inside_functions_and_packages():
    # known answers: stages.train_horizon_policy imports ahmpc.train inside its job function;
    # ahmpc.config is imported by every stage; the package __init__ runs on every import
    closure = {str(f.relative_to(SRC)) for f in import_closure("ahmpc.stages.train_horizon_policy")}
    assert {"ahmpc/train.py", "ahmpc/config.py", "ahmpc/__init__.py", "ahmpc/runtime/cli.py"} <= closure
    # and nothing outside the package (numpy, torch...) nor an unrelated stage
    assert all(f.startswith("ahmpc/") for f in closure)
    assert "ahmpc/stages/report.py" not in closure
    # importing any module runs ahmpc/__init__.py, which imports ahmpc.registration
    assert "ahmpc/registration.py" in {str(f.relative_to(SRC)) for f in import_closure("ahmpc.errors")}


def test_a_notebook_brings_its_imports():
    # known answer: the value-function notebook reads the value functions and runs the
    # paired comparisons of ahmpc.analysis; the stage module itself imports neither
    module, deps = stage_modules()["notebooks"]
    closure = {str(f.relative_to(SRC)) for f in stage_closure(module, deps)}
    assert {"ahmpc/value_function.py", "ahmpc/analysis/intervals.py", "ahmpc/analysis/notebook.py"} <= closure
    assert "ahmpc/value_function.py" not in {str(f.relative_to(SRC)) for f in import_closure(module)}


def test_uncovered_finds_a_missing_file():
    files = {ROOT / "src/ahmpc/config.py", ROOT / "src/ahmpc/mpc/ocp.py"}
    assert uncovered(files, ["src/ahmpc/mpc"]) == ["src/ahmpc/config.py"]
    assert uncovered(files, ["src/ahmpc"]) == []  # the package as a whole
    assert uncovered(files, ["src/ahmpc/mp"]) == ["src/ahmpc/config.py", "src/ahmpc/mpc/ocp.py"]  # no prefix match


@pytest.mark.parametrize("stage", sorted(stage_modules()))
def test_dvc_yaml_lists_the_import_closure_of_every_stage(stage):
    module, deps = stage_modules()[stage]
    assert module_file(module) is not None, f"dvc.yaml: stage {stage!r} runs {module}, which is not under src/"
    missing = uncovered(stage_closure(module, deps), deps)
    assert not missing, f"dvc.yaml: stage {stage!r} misses deps {missing}"


def test_every_output_persists():
    """Without ``persist: true`` DVC deletes a stage's outputs before its command runs, i.e.
    before the stage has checked its inputs; the stages replace their outputs atomically."""
    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    plain = [f"{name}: {out}" for name, stage in stages.items() for out in stage.get("outs", [])
             if not (isinstance(out, dict) and next(iter(out.values())).get("persist") is True)]
    assert not plain, f"dvc.yaml: outputs without `persist: true`: {plain}"


@pytest.mark.parametrize("stage", ["figures", "report"])
def test_the_design_choice_defaults_the_stage_shows_are_its_parameters(stage):
    """Both stages mark the variant ``params.yaml`` uses in every ablation (``statistics.
    ablation_defaults``, keys in ``ABLATION_TITLES``): a changed default must rerun them."""
    from ahmpc.analysis.statistics import ABLATION_TITLES

    params = [str(p) for p in yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"][stage]["params"]]
    missing = [key for _, key in ABLATION_TITLES.values()
               if not any(key == p or key.startswith(p + ".") for p in params)]
    assert not missing, f"dvc.yaml stage {stage} lacks the params {missing}"


def _covers(deps: list[str], path: str) -> bool:
    return any(path == d.rstrip("/") or path.startswith(d.rstrip("/") + "/") for d in deps)


@pytest.mark.parametrize("stage", sorted(stage_modules()))
def test_a_stage_depends_on_no_source_it_does_not_import(stage):
    """No dep file outside the stage's import closure: a change of the learner's code (SAC,
    ``ahmpc.train``) must not invalidate the collection and the fixed-horizon evaluations."""
    module, deps = stage_modules()[stage]
    closure = {str(f.relative_to(ROOT)) for f in stage_closure(module, deps)}
    extra = [d for d in deps if d.startswith("src/") and not any(_covers([d], f) for f in closure)]
    assert not extra, f"dvc.yaml: stage {stage!r} depends on {extra}, which it does not import"


@pytest.mark.parametrize("stage", ["collect_fixed_horizon", "evaluate_fixed_horizons", "ablations",
                                   "train_supervised_predictor", "evaluate_baselines", "evaluate_headroom"])
def test_the_stages_without_a_learner_do_not_depend_on_its_code(stage):
    _, deps = stage_modules()[stage]
    learner = ["src/ahmpc/agents/sac.py", "src/ahmpc/train.py", "src/ahmpc/stages/recipe.py"]
    assert not [f for f in learner if _covers(deps, f)]


def test_bytecode_is_not_part_of_a_stages_code():
    """Python writes ``__pycache__`` beside the sources wherever the tests or a tool ran; DVC
    hashes a folder dep with every file in it, so without the ignore a clone that ran the tests
    would see every stage with a folder dep as changed. Asked of DVC itself (its ``.dvcignore``
    reading), the sources stay in."""
    from dvc.repo import Repo

    ignore = Repo(str(ROOT)).dvcignore
    cache = ROOT / "src" / "ahmpc" / "mpc" / "__pycache__"
    assert ignore.is_ignored_dir(str(cache))
    assert ignore.is_ignored_file(str(cache / "core.cpython-311.pyc"))
    assert ignore.is_ignored_file(str(ROOT / "src" / "ahmpc" / "stray.pyc"))
    assert not ignore.is_ignored_file(str(ROOT / "src" / "ahmpc" / "config.py"))

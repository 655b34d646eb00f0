"""Stage ``notebooks``: execute the analysis notebooks and publish them as HTML.

``python -m ahmpc.stages.notebooks [--root .] [--out reports/notebooks] [--notebooks notebooks]``

Every ``<notebooks>/*.py`` (jupytext percent script) is converted to a notebook, executed with
papermill on the ``python3`` kernel (this venv's interpreter) with the parameter
``ROOT=<absolute root>`` and the root as working directory, and exported with nbconvert to
``<root>/<out>/<name>.html`` (figures embedded as PNG). The notebooks run side by side, one
worker process each, as many at once as the machine has cores (:func:`ahmpc.runtime.pool.run_pool`).
The executed ``.ipynb`` lives in a temporary directory only. The notebooks read pipeline outputs
and write nothing.

A failing notebook fails the stage (after the others have run) with the failing cell's error;
its HTML is not written.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

from ahmpc.runtime.cli import cli
from ahmpc.runtime.timing import Timer

# The project's notebooks, next to src/ (the default when run from elsewhere than the root).
NOTEBOOKS_DIR = Path(__file__).resolve().parents[3] / "notebooks"
KERNEL = "python3"
CELL_TIMEOUT_S = 600


def ensure_kernel(name: str = KERNEL) -> list[str]:
    """Return the kernel's argv, installing this interpreter's ipykernel spec if it is missing.

    jupyter_client runs a spec whose argv[0] is ``python``/``python3`` with ``sys.executable``,
    so the stock spec of ``ipykernel install --sys-prefix`` starts this venv's Python.
    """
    from jupyter_client.kernelspec import KernelSpecManager, NoSuchKernel

    ksm = KernelSpecManager()
    try:
        spec = ksm.get_kernel_spec(name)
    except NoSuchKernel:
        from ipykernel.kernelspec import install

        install(kernel_name=name, prefix=sys.prefix)
        print(f"[notebooks] installed kernelspec '{name}' into {sys.prefix}", flush=True)
        spec = KernelSpecManager().get_kernel_spec(name)
    argv = list(spec.argv)
    py = {"python", f"python{sys.version_info[0]}", "python%i.%i" % sys.version_info[:2]}
    if argv and argv[0] in py:
        argv[0] = sys.executable
    if argv and Path(argv[0]).resolve() != Path(sys.executable).resolve():
        print(f"[notebooks] warning: kernel '{name}' runs {argv[0]}, not {sys.executable}", flush=True)
    return argv


def _kernel_env() -> dict[str, str]:
    """Environment for the kernel: inline figures (a global MPLBACKEND=Agg would hide them)."""
    env = dict(os.environ)
    env.pop("MPLBACKEND", None)
    src = str(Path(__file__).resolve().parents[2])  # the ahmpc the stage itself imports
    env["PYTHONPATH"] = os.pathsep.join([src] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p and p != src])
    return env


def _cell_error(exc: BaseException) -> str:
    parts = [type(exc).__name__]
    for attr in ("ename", "evalue"):
        if getattr(exc, attr, None):
            parts.append(str(getattr(exc, attr)))
    text = str(exc)
    return " / ".join(parts) + ("\n" + text if text else "")


def execute_notebook(script: Path, root: Path, html_path: Path, workdir: Path) -> float:
    """Convert ``script``, execute it with ROOT=root, write ``html_path``; return seconds."""
    import jupytext
    import papermill as pm
    from nbconvert import HTMLExporter

    t0 = time.perf_counter()
    nb = jupytext.read(script)
    nb.metadata["kernelspec"] = {"name": KERNEL, "display_name": "Python 3", "language": "python"}
    src = workdir / f"{script.stem}.ipynb"
    out = workdir / f"{script.stem}.executed.ipynb"
    jupytext.write(nb, src, fmt="ipynb")
    saved = dict(os.environ)
    os.environ.clear()
    os.environ.update(_kernel_env())  # papermill starts the kernel with os.environ
    try:
        executed = pm.execute_notebook(str(src), str(out), parameters={"ROOT": str(root)}, kernel_name=KERNEL,
                                       cwd=str(root), progress_bar=False, log_output=False,
                                       request_save_on_cell_execute=False, execution_timeout=CELL_TIMEOUT_S)
    finally:
        os.environ.clear()
        os.environ.update(saved)
    body, _ = HTMLExporter(template_name="lab").from_notebook_node(executed)
    html_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = html_path.with_suffix(".html.tmp")
    tmp.write_text(body, encoding="utf-8")
    tmp.replace(html_path)
    return time.perf_counter() - t0


def notebook_job(script: Path, root: Path, html: Path, workdir: Path) -> tuple[float | None, str | None]:
    """A pool job: :func:`execute_notebook`, then ``(seconds, None)``, or ``(None, the failing
    cell's error)`` with no HTML left behind, so that the other notebooks still run."""
    try:
        return execute_notebook(script, root, html, workdir), None
    except Exception as exc:  # noqa: BLE001 - reported by run_notebooks, the stage fails
        html.unlink(missing_ok=True)
        return None, _cell_error(exc)


def run_notebooks(root: Path | str, out_dir: Path | str, notebooks_dir: Path | str | None = None,
                  names: list[str] | None = None) -> list[Path]:
    """Execute every notebook script of ``notebooks_dir`` against ``root``; return the HTML paths.

    ``out_dir`` is taken relative to ``root`` unless absolute. Raises ``RuntimeError`` naming the
    failing notebooks and their cell errors after all notebooks were tried.
    """
    root = Path(root).resolve()
    out_dir = Path(out_dir)
    out_dir = out_dir if out_dir.is_absolute() else root / out_dir
    nb_dir = Path(notebooks_dir) if notebooks_dir is not None else NOTEBOOKS_DIR
    scripts = sorted(p for p in nb_dir.glob("*.py") if not p.name.startswith("_"))
    if names:
        scripts = [p for p in scripts if p.stem in names]
    if not scripts:
        raise FileNotFoundError(f"no notebook scripts (*.py) in {nb_dir}")
    argv = ensure_kernel()
    print(f"[notebooks] {len(scripts)} notebook(s) from {nb_dir}, ROOT={root}, kernel {KERNEL}: {argv[0]}", flush=True)
    from ahmpc.runtime.pool import run_pool

    written, failures = [], []
    htmls = [out_dir / f"{script.stem}.html" for script in scripts]
    done = 0

    def report(i: int, result: tuple[float | None, str | None]) -> None:
        nonlocal done
        done += 1
        (dt, msg), script, html = result, scripts[i], htmls[i]
        if msg is not None:
            print(f"[notebooks] {done}/{len(scripts)} {script.name} FAILED:\n{msg}", flush=True)
        else:
            print(f"[notebooks] {done}/{len(scripts)} {script.name} -> {html} ({dt:.1f} s, "
                  f"{html.stat().st_size / 1e3:.0f} kB)", flush=True)

    with tempfile.TemporaryDirectory(prefix="ahmpc-notebooks-") as tmp:
        jobs = [(script, root, html, Path(tmp)) for script, html in zip(scripts, htmls)]
        results = run_pool(notebook_job, jobs, min(len(jobs), os.cpu_count() or 1), "notebooks", on_done=report)
    for script, html, (_, msg) in zip(scripts, htmls, results):
        if msg is None:
            written.append(html)
        else:
            failures.append(f"{script.name}: {msg}")
    if failures:
        raise RuntimeError("notebook(s) failed:\n" + "\n\n".join(failures))
    return written


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--root", default=".", help="project root holding data/ and reports/ (default: .)")
    p.add_argument("--out", default="reports/notebooks", help="HTML directory, relative to the root unless absolute")
    p.add_argument("--notebooks", default=None,
                   help="directory of the notebook scripts (default: ./notebooks if present, else the package's)")
    p.add_argument("names", nargs="*", help="only these notebooks (stems), default all")
    args = p.parse_args(argv)
    nb_dir = Path(args.notebooks) if args.notebooks else (Path("notebooks") if Path("notebooks").is_dir() else NOTEBOOKS_DIR)
    root = Path(args.root).resolve()
    with Timer(root, "notebooks"):
        try:
            run_notebooks(root, args.out, nb_dir, args.names or None)
        except RuntimeError as exc:
            raise SystemExit(f"[notebooks] {exc}") from None


if __name__ == "__main__":
    cli(main)

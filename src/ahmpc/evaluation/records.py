"""Where every record of the study lives: one place for the paths of ``data/`` and ``reports/``.

Stages, report, figures, notebooks and tests take their paths from :class:`Records`, so
a record's location is written once. ``Records(root)`` is the project root (the folder
holding ``dvc.yaml``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


@dataclass(frozen=True)
class Records:
    """Paths of the pipeline's records under ``root``."""

    root: Path

    def __init__(self, root: str | Path = "."):
        object.__setattr__(self, "root", Path(root))

    @property
    def data(self) -> Path:
        return self.root / "data"

    @property
    def reports(self) -> Path:
        return self.root / "reports"

    # stored episode sets (stage make_test_sets)
    def test_set(self, system: str) -> Path:
        return self.data / "test_sets" / f"{system}.json"

    # fixed-horizon data and value functions (stage collect_fixed_horizon)
    def fixed_dir(self, system: str) -> Path:
        return self.data / "fixed" / system

    def fixed_horizon_dir(self, system: str, N: int) -> Path:
        return self.fixed_dir(system) / f"N{N}"

    def fixed_value_function(self, system: str, N: int) -> Path:
        return self.fixed_horizon_dir(system, N) / "value_function.json"

    def collection_table(self, system: str) -> Path:
        return self.reports / "fixed" / f"{system}_collection.csv"

    # SAC runs (stage train_horizon_policy)
    def rl_dir(self, system: str) -> Path:
        return self.data / "rl" / system

    def rl_seed_dir(self, system: str, seed: int) -> Path:
        return self.rl_dir(system) / f"seed{seed}"

    def training_curve(self, system: str) -> Path:
        return self.reports / "rl" / f"{system}_curve.csv"

    def training_summary(self, system: str) -> Path:
        return self.reports / "rl" / f"{system}_training.json"

    # evaluations (stages evaluate_fixed_horizons, evaluate_horizon_policy); kind: fixed | rl
    def steps(self, system: str, kind: str) -> Path:
        return self.data / "eval" / system / f"{kind}_steps.parquet"

    def episodes(self, system: str, kind: str) -> Path:
        return self.reports / "eval" / f"{system}_{kind}_episodes.csv"

    def recordings(self, system: str, kind: str) -> Path:
        return self.data / "recordings" / system / kind

    # ablations (stage ablations)
    def ablation_dir(self, system: str) -> Path:
        return self.data / "ablations" / system

    def ablation_episodes(self, system: str) -> Path:
        return self.reports / "ablations" / f"{system}_episodes.csv"

    # stage wall times, benchmark, figures, results page
    def timing(self, stage: str) -> Path:
        return self.reports / "timings" / f"{stage}.json"

    @property
    def timings_dir(self) -> Path:
        return self.reports / "timings"

    @property
    def bench(self) -> Path:
        return self.reports / "bench" / "mpc.json"

    @property
    def figures_dir(self) -> Path:
        return self.reports / "figures"

    @property
    def metrics(self) -> Path:
        return self.reports / "metrics.json"

    @property
    def results_page(self) -> Path:
        return self.reports / "results.md"

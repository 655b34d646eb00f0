"""Stage ``make_test_sets``: draw and store the test episodes of both systems."""

from __future__ import annotations

from pathlib import Path

from ahmpc.config import SYSTEMS
from ahmpc.evaluation.test_set import draw_test_set, save_test_set, test_set_path
from ahmpc.stages.common import Timer, load, parser


def main(argv: list[str] | None = None) -> None:
    args = parser(__doc__).parse_args(argv)
    cfg = load(args)
    with Timer(Path(args.root), "make_test_sets"):
        for system in SYSTEMS:
            episodes = draw_test_set(cfg, system)
            path = test_set_path(Path(args.root), system)
            save_test_set(episodes, path, system, cfg.test.seed)
            print(f"[make_test_sets] {system}: {len(episodes)} episodes -> {path}")


if __name__ == "__main__":
    main()

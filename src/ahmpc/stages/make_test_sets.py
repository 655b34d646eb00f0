"""Stage ``make_test_sets``: draw and store the test episodes of both systems (each file written atomically)."""

from __future__ import annotations

from ahmpc.config import SYSTEMS
from ahmpc.evaluation.records import Records
from ahmpc.evaluation.test_set import draw_test_set, save_test_set
from ahmpc.stages.common import Timer, cli, load, parser


def main(argv: list[str] | None = None) -> None:
    args = parser(__doc__).parse_args(argv)
    cfg = load(args)
    with Timer(args.root, "make_test_sets"):
        drawn = {system: draw_test_set(cfg, system) for system in SYSTEMS}  # everything before any write
        for system, episodes in drawn.items():
            path = Records(args.root).test_set(system)
            save_test_set(episodes, path, system, cfg.test.seed)
            print(f"[make_test_sets] {system}: {len(episodes)} episodes -> {path}")


if __name__ == "__main__":
    cli(main)

"""Stage ``make_episode_sets``: draw and store the validation, test and evaluation episodes of
both systems (``data/episode_sets/<set>/<system>.json``, each file written atomically, every set
drawn before any is written)."""

from __future__ import annotations

from ahmpc.config import EPISODE_SETS, SYSTEMS
from ahmpc.rollout.episode_sets import draw_episode_set, save_episode_set
from ahmpc.rollout.records import Records
from ahmpc.runtime.cli import cli, load, parser
from ahmpc.runtime.timing import Timer


def main(argv: list[str] | None = None) -> None:
    args = parser(__doc__).parse_args(argv)
    cfg = load(args)
    with Timer(args.root, "make_episode_sets"):
        drawn = {(name, system): draw_episode_set(cfg, system, name) for name in EPISODE_SETS for system in SYSTEMS}
        for (name, system), episodes in drawn.items():
            path = Records(args.root).episode_set(system, name)
            save_episode_set(episodes, path, system, cfg.episode_set(name).seed)
            print(f"[make_episode_sets] {name} {system}: {len(episodes)} episodes -> {path}")


if __name__ == "__main__":
    cli(main)

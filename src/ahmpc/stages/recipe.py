"""The learner's recipe: the options the stage ``learner_ablations`` chose on the validation set.

``reports/ablations/<system>_learner_recipe.json`` holds, per learner option of
:data:`ahmpc.config.ABLATIONS` (stage ``learner_ablations``), its params key, the default, the
chosen value and every variant's paired validation gain over the default with its interval
(``chosen_on: "validation"``). With ``learner.recipe: screened`` the stages that train or
rebuild the horizon policy (``train_horizon_policy``, ``evaluate_horizon_policy``, the
recordings) use the defaults of ``params.yaml`` overridden by the chosen values
(:func:`learner_config`); with ``defaults`` the file is not read. The screen itself always
varies the defaults of ``params.yaml`` and never reads a recipe.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from ahmpc.config import (LEARNER_ABLATIONS, Config, ConfigError, _coerce, _type_at, ablations_of, replaced_at,
                          value_at)
from ahmpc.rollout.records import Records
from ahmpc.runtime.cli import InputError

CHOSEN_ON = "validation"  # the one episode set a recipe may be chosen on


def apply_recipe(cfg: Config, chosen: dict[str, Any], source: str) -> Config:
    """``cfg`` with every params key of ``chosen`` (a learner option's key -> its value as JSON
    spells it) set; :class:`InputError` names ``source`` and the key on an unknown key or a bad value."""
    paths = {a.path for a in ablations_of(LEARNER_ABLATIONS)}
    for path, value in chosen.items():
        if path not in paths:
            raise InputError(f"{source}: unknown learner option {path!r} (expected one of {sorted(paths)})")
        try:
            cfg = replaced_at(cfg, path, _coerce(_type_at(path), value, path))
        except ConfigError as exc:
            raise InputError(f"{source}: {exc}") from None
    try:
        for section in ("learner", "sac"):
            getattr(cfg, section).validate(section)
    except ConfigError as exc:
        raise InputError(f"{source}: {exc}") from None
    return cfg


def read_recipe(path: Path, system: str) -> dict[str, Any]:
    """The chosen values of the recipe file ``path`` of ``system`` (params key -> value);
    :class:`InputError` (one line naming the file) if it is missing or malformed."""
    if not path.is_file():
        raise InputError(f"{path} not found; run `dvc repro learner_ablations` (or set learner.recipe: defaults)")
    try:
        doc = json.loads(path.read_text())
        if doc["system"] != system:
            raise InputError(f"{path}: system {doc['system']!r}, expected {system!r}")
        if doc["chosen_on"] != CHOSEN_ON:
            raise InputError(f"{path}: chosen_on {doc['chosen_on']!r}, a recipe is chosen on {CHOSEN_ON!r} only")
        return {option["key"]: option["chosen"] for option in doc["options"]}
    except (ValueError, KeyError, TypeError) as exc:  # JSONDecodeError is a ValueError
        raise InputError(f"{path}: not a learner recipe ({type(exc).__name__}: {exc})") from None


def learner_config(cfg: Config, root: Path, system: str) -> tuple[Config, list[Path]]:
    """The configuration a horizon policy of ``system`` is trained and rebuilt with, and the files
    it was read from: ``cfg`` itself with ``learner.recipe: defaults``, else ``cfg`` overridden by
    ``system``'s recipe file."""
    if cfg.learner.recipe == "defaults":
        return cfg, []
    path = Records(root).learner_recipe(system)
    return apply_recipe(cfg, read_recipe(path, system), str(path)), [path]


def recipe_document(cfg: Config, system: str, comparisons, chosen: dict[str, str], seeds) -> dict[str, Any]:
    """The recipe file of ``system`` from the screen's paired comparisons (rows of
    :func:`ahmpc.analysis.intervals.ablation_comparisons`) and the variants the selection rule
    chose (:func:`ahmpc.analysis.statistics.chosen_recipe`, ablation label -> variant as the
    records spell it): every option with its default, chosen value and variants' gains."""
    from ahmpc.config import to_dict

    options = []
    for a in ablations_of(LEARNER_ABLATIONS):
        default = value_at(cfg, a.path)
        typed = {str(v): v for v in getattr(cfg.ablations, a.option)} | {str(default): default}
        rows = comparisons[comparisons.ablation == a.label]
        options.append({
            "ablation": a.label, "key": a.path, "default": to_dict(default),
            "chosen": to_dict(typed[chosen.get(a.label, str(default))]),
            "replaced": chosen.get(a.label, str(default)) != str(default),
            "variants": [{"variant": to_dict(typed[r.variant]), "gain": float(r.gain),
                          "ci": [float(r.gain_lo), float(r.gain_hi)], "pairs": int(r.pairs)}
                         for r in rows.itertuples()]})
    return {"system": system, "chosen_on": cfg.ablations.episode_set, "confidence": cfg.statistics.confidence,
            "seeds": [int(s) for s in seeds],
            "rule": "a variant replaces the default only if its paired gain's interval is above 0",
            "options": options}

"""The README and the docs against the committed records and the project's own rules.

- Every interval the README's results quote (``x [lo, hi]`` or ``[lo, hi]``) is one of the committed
  JSON records under ``reports/`` (timings and partial runs aside), to the digits shown: a number
  copied by hand goes stale when the study reruns, and this test then fails. An interval quoted after
  a system's name in the same bullet ("cart-pendulum", "unicycle") must be a record of that
  system (under its key or in a file named after it); which policy it belongs to is not checked.
- The README is short, the docs speak of the project as it is (no session or issue numbers, no
  numbered studies, no machine paths), cite no file outside the repository, and every file
  under ``docs/evidence/`` is cited from a doc.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
NUMBER = r"[-+]?\d[\d,]*(?:\.\d+)?"
INTERVAL = re.compile(rf"(?:({NUMBER})\s+)?\[({NUMBER}),\s+({NUMBER})\]")


def _value(text: str) -> float:
    return float(text.replace(",", ""))


def _tolerance(text: str) -> float:
    """Half a unit of the last digit shown (``2.21`` -> 0.005, ``-388.1`` -> 0.05, ``15`` -> 0.5)."""
    decimals = len(text.split(".")[1]) if "." in text else 0
    return 0.5 * 10.0 ** -decimals + 1e-12


SYSTEM_NAMES = {"cart_pendulum": re.compile(r"cart-pendulum", re.IGNORECASE),
                "collision_avoidance": re.compile(r"unicycle|collision avoidance", re.IGNORECASE)}


def readme_intervals(text: str) -> list[tuple[str | None, str, str, str | None]]:
    """The ``(centre or None, lo, hi, system or None)`` of every interval in the README's
    ``## Results`` section; the system is the one named last before it in the same bullet."""
    section = text.split("\n## Results", 1)[1].split("\n## ", 1)[0]
    section = re.sub(r"\]\([^)]*\)", "]", section)  # a markdown link's target is no interval
    out = []
    for bullet in re.split(r"\n(?=- )", section):
        for m in INTERVAL.finditer(bullet):
            named = [(n.end(), system) for system, name in SYSTEM_NAMES.items() for n in name.finditer(bullet, 0, m.start())]
            out.append((*m.groups(), max(named)[1] if named else None))
    return out


def record_intervals(node, path: tuple[str, ...] = ()) -> Iterator[tuple[float | None, float, float, tuple[str, ...]]]:
    """Every ``[lo, hi]`` pair of a JSON record, with its centre where the record gives one (the
    ``mean_gain``, ``mean`` or ``iqm`` beside a ``ci95`` / ``iqm_ci95``, the ``gain`` beside a
    ``ci``) and its path of keys; a row with ``gain``, ``gain_lo`` and ``gain_hi`` (the
    ablation comparisons) is an interval too."""
    if isinstance(node, dict):
        if all(isinstance(node.get(k), (int, float)) for k in ("gain", "gain_lo", "gain_hi")):
            yield float(node["gain"]), float(node["gain_lo"]), float(node["gain_hi"]), (*path, "gain")
        for key, value in node.items():
            if (isinstance(value, list) and len(value) == 2
                    and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
                centre = None
                if key == "ci95":
                    centre = node.get("mean_gain", node.get("mean"))
                elif key == "ci":
                    centre = node.get("gain")
                elif key.endswith("_ci95"):
                    centre = node.get(key[: -len("_ci95")])
                yield (centre if isinstance(centre, (int, float)) else None, float(value[0]), float(value[1]),
                       (*path, str(key)))
            else:
                yield from record_intervals(value, (*path, str(key)))
    elif isinstance(node, list):
        for i, value in enumerate(node):
            yield from record_intervals(value, (*path, str(i)))


def committed_records(root: Path) -> list[tuple[float | None, float, float, tuple[str, ...]]]:
    """Every interval of the committed JSON records; a record's path starts with its file's path."""
    out = []
    for path in sorted((root / "reports").rglob("*.json")):
        if "timings" in path.parts or ".partial" in str(path):
            continue
        out += record_intervals(json.loads(path.read_text()), (path.relative_to(root).as_posix(),))
    return out


def matches(quoted: tuple[str | None, str, str, str | None], record: tuple[float | None, float, float, tuple[str, ...]]) -> bool:
    """The quoted interval is the record's to the digits shown, and of the system the README names."""
    centre, lo, hi, system = quoted
    ok = (abs(_value(lo) - record[1]) <= _tolerance(lo)) and (abs(_value(hi) - record[2]) <= _tolerance(hi))
    if centre is not None:
        ok = ok and record[0] is not None and abs(_value(centre) - record[0]) <= _tolerance(centre)
    if system is not None:
        ok = ok and any(system in part for part in record[3])
    return ok


def test_interval_matching_on_hand_made_records():
    records = list(record_intervals({"cart_pendulum": {"mean_gain": -15.0087, "ci95": [-24.0313, -8.9954],
                                                       "ci95_whole_runs": [-30.703, -6.8496]},
                                     "b": [{"iqm": 1.5, "iqm_ci95": [1.0, 2.0]}]}, ("metrics.json",)))
    assert [r[:3] for r in records] == [(-15.0087, -24.0313, -8.9954), (None, -30.703, -6.8496), (1.5, 1.0, 2.0)]
    assert records[0][3] == ("metrics.json", "cart_pendulum", "ci95") and records[2][3] == ("metrics.json", "b", "0", "iqm_ci95")
    rows = list(record_intervals({"comparisons": [{"gain": 2.5, "gain_lo": 1.3, "gain_hi": 4.2}],
                                  "variants": [{"gain": -14.08, "ci": [-25.35, -5.42]}]}, ("recipe.json",)))
    assert [r[:3] for r in rows] == [(2.5, 1.3, 4.2), (-14.08, -25.35, -5.42)]
    assert rows[0][3] == ("recipe.json", "comparisons", "0", "gain")
    assert any(matches(("-15.01", "-24.03", "-9.00", None), r) for r in records)
    assert any(matches((None, "-30.70", "-6.85", "cart_pendulum"), r) for r in records)
    assert not any(matches(("-15.02", "-24.03", "-9.00", None), r) for r in records)  # the centre is checked
    assert not any(matches(("-15.01", "-24.03", "-9.01", None), r) for r in records)  # to the digit shown
    assert not any(matches(("-15.01", "-24.03", "-9.00", "collision_avoidance"), r) for r in records)  # and the system
    assert readme_intervals("x\n## Results\n- RL -15.01 [-24.03, -9.00]; unicycle: [-30.70, -6.85]; "
                            "[a](b) [x](y)\n- Cart-pendulum 1 [2, 3]\n## Next\n1 [2, 3]") == [
        ("-15.01", "-24.03", "-9.00", None), (None, "-30.70", "-6.85", "collision_avoidance"),
        ("1", "2", "3", "cart_pendulum")]


def test_readme_intervals_are_the_committed_records():
    records = committed_records(ROOT)
    quoted = readme_intervals(README.read_text())
    assert quoted, "the README's results quote no interval"
    stale = [q for q in quoted if not any(matches(q, r) for r in records)]
    assert not stale, f"README intervals found in no committed record under reports/: {stale}"


def test_readme_is_short():
    assert len(README.read_text().splitlines()) <= 200


DOCS = [README, ROOT / "params.yaml", *sorted((ROOT / "docs").glob("*.md")), *sorted((ROOT / "src").rglob("*.py"))]
HISTORY = re.compile(r"\bsessions? \d+|\bstudy ?\d+\b|\bissue #?\d+|/work/|/home/|/tmp/[A-Za-z]", re.IGNORECASE)


@pytest.mark.parametrize("path", DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_history_in_the_tree(path: Path):
    hits = [f"{i}: {line.strip()}" for i, line in enumerate(path.read_text().splitlines(), 1) if HISTORY.search(line)]
    assert not hits, f"{path.relative_to(ROOT)} speaks of sessions, issues, numbered studies or machine paths: {hits}"


def test_no_citation_of_files_outside_the_repository():
    """The study's design is ``docs/design.md``; no text cites the spec it was written from."""
    texts = [README, *sorted((ROOT / "docs").rglob("*.md")), *sorted((ROOT / "notebooks").glob("*.py")),
             *sorted((ROOT / "src").rglob("*.py")), *sorted((ROOT / "tests").glob("*.py"))]
    spec = re.compile(r"\bSPEC(\.md|\s+\d)")
    assert not [p.name for p in texts if p.name != "test_docs.py" and spec.search(p.read_text())]


def test_every_evidence_file_is_cited():
    """A file under ``docs/evidence/`` is cited by its path, a brace pattern that expands to it
    (``vf_minimum_N{5,10}_validation.json``) or a cited folder above it, from a doc outside or
    inside ``docs/evidence/``."""
    evidence = ROOT / "docs" / "evidence"
    texts = "\n".join(p.read_text() for p in [README, *sorted((ROOT / "docs").glob("*.md")), ROOT / "CHANGELOG.md"])
    refs = re.findall(r"evidence/([A-Za-z0-9_./{},*-]+)", texts)
    for doc in sorted(evidence.rglob("*.md")):  # a doc under docs/evidence/ cites by paths relative to it
        base = doc.parent.relative_to(evidence).as_posix()
        for ref in re.findall(r"[`(]([A-Za-z0-9_./{},*-]+)[`)]", doc.read_text()):
            ref = ref.split("docs/evidence/", 1)[-1]
            refs.append(ref if base == "." else f"{base}/{ref}")
    cited = {c for ref in refs for c in _expand(ref.rstrip(".,"))}
    uncited = [rel for rel in (p.relative_to(evidence).as_posix() for p in sorted(evidence.rglob("*")) if p.is_file())
               if not any(rel == c or rel.startswith(c.rstrip("/") + "/") for c in cited if c)]
    assert not uncited, f"docs/evidence/ files no doc cites: {uncited}"


def _expand(ref: str) -> list[str]:
    m = re.search(r"\{([^{}]*)\}", ref)
    if not m:
        return [ref]
    return [x for alt in m.group(1).split(",") for x in _expand(ref[: m.start()] + alt + ref[m.end():])]

"""Episode recordings: the plants describe their drawing, rerun.py writes it; read files back."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ahmpc.envs import make_plant
from ahmpc.logging.rerun import read_entity_counts, read_entity_rows, read_static_entities, record_episode
from ahmpc.logging.scene import Arrows, Boxes, Circles, Lines, Points, Scene
from ahmpc.tools.bench_bookkeeping import row_logged, synthetic_steps

T = 7


def _steps(plant, seed: int, horizons) -> list[dict]:
    """``T`` plant steps with synthetic predictions, framed as the runner frames them, each with a
    key the recording does not know."""
    steps = synthetic_steps(plant, seed, list(horizons)[:T])
    for step in steps:
        step["unknown_key"] = "ignored"
    return steps


def test_cart_pendulum_recording(cfg, tmp_path):
    plant = make_plant(cfg, "cart_pendulum")
    steps = _steps(plant, 0, [1 + 3 * t for t in range(T)])  # the horizon changes over the episode
    out = record_episode(tmp_path / "sub" / "cp.rrd", plant.recording_scene(), steps, title="cart test")
    assert out == tmp_path / "sub" / "cp.rrd" and out.is_file()
    assert [p.name for p in out.parent.iterdir()] == ["cp.rrd"]  # no temporary file left

    counts = read_entity_counts(out)
    per_step = [
        "plant/state/eta", "plant/state/v", "plant/state/beta", "plant/state/omega",
        "plant/input/force", "plant/reference/eta_r",
        "mpc/N", "mpc/solve_time_ms", "mpc/success",
        "cost/stage", "cost/performance", "cost/computation", "cost/constraint",
        "mpc/prediction/eta", "mpc/prediction/beta", "mpc/prediction/eta_r",
        "world/cart", "world/pole", "world/prediction/pole_tip", "world/reference",
    ]
    for entity in per_step:
        assert counts.get(entity) == T, (entity, counts.get(entity))
    assert {"title", "world/track"} <= read_static_entities(out)
    assert counts["title"] == 0
    assert not any(e.startswith("__") for e in counts)


def test_collision_avoidance_recording(cfg, tmp_path):
    plant = make_plant(cfg, "collision_avoidance")
    steps = _steps(plant, 1, [2 + t for t in range(T)])
    out = record_episode(tmp_path / "ca.rrd", plant.recording_scene(), steps, title="ca test")
    counts = read_entity_counts(out)
    per_step = [
        "plant/state/px", "plant/state/py", "plant/state/theta",
        "plant/input/speed", "plant/input/turn_rate",
        "mpc/N", "mpc/solve_time_ms", "cost/stage", "cost/constraint",
        "world/prediction", "world/vehicle", "world/vehicle/heading", "world/trail",
        "world/reference_point", "world/obstacles/projected", "world/obstacles/projection_drift",
    ]
    for entity in per_step:
        assert counts.get(entity) == T, (entity, counts.get(entity))
    static = read_static_entities(out)
    assert {"title", "world/obstacles/true", "world/reference_path", "world/goal"} <= static
    for entity in ("world/obstacles/true", "world/reference_path", "world/goal"):
        assert counts[entity] == 0


@pytest.mark.parametrize("system", ["cart_pendulum", "collision_avoidance"])
def test_columns_hold_the_rows_of_one_log_call_per_step(cfg, tmp_path, system):
    plant = make_plant(cfg, system)
    steps = _steps(plant, 2, [2 + 2 * t for t in range(T)])
    steps[3]["drawing"] = plant.recording_frame(steps[3]["x"], np.full((9, plant.model.nx), np.nan), plant.mpc_parameters(8))
    del steps[4]["solve_time_s"]  # a step without a value: no row, not a cleared one
    for t, step in enumerate(steps):  # a drawing whose number of instances and components change
        labels = [f"p{i}" for i in range(t + 1)] if t % 2 else None
        step["drawing"].drawing["test/points"] = Points(np.arange(2.0 * (t + 1)).reshape(-1, 2), (1, 2, 3), 0.1, labels)
    columns = read_entity_rows(record_episode(tmp_path / "columns.rrd", plant.recording_scene(), steps))
    rows = read_entity_rows(row_logged(tmp_path / "rows.rrd", plant.recording_scene(), steps))
    assert columns == rows
    assert 4 not in columns["mpc/solve_time_ms"] and len(columns["mpc/N"]) == T
    assert columns["mpc/N"][5] == {"Scalars:scalars": [12.0]}
    assert len(columns["test/points"][4]["Points2D:positions"]) == 5 and "Points2D:labels" not in columns["test/points"][4]
    assert columns["test/points"][5]["Points2D:labels"] == [f"p{i}" for i in range(6)]
    drawn = [e for e in columns if e.startswith("world/")]
    assert drawn and all(len(columns[e]) >= T - 1 for e in drawn)


# what each primitive's geometry is in the file: archetype component -> primitive field (the test's own table)
GEOMETRY = {Lines: {"LineStrips2D:strips": "strips"}, Points: {"Points2D:positions": "points"},
            Circles: {"Ellipses2D:centers": "centers"},
            Boxes: {"Boxes2D:centers": "centers", "Boxes2D:half_sizes": "half_sizes"},
            Arrows: {"Arrows2D:origins": "origins", "Arrows2D:vectors": "vectors"}}


def _expected_scalars(scene, step) -> dict[str, float]:
    """What a step should log as scalars, read off the step by the test itself."""
    out = {f"plant/state/{n}": v for n, v in zip(scene.state_names, step["x"])}
    out |= {f"plant/input/{n}": v for n, v in zip(scene.input_names, np.atleast_1d(step["u"]))}
    out |= {"mpc/N": step["N"], "mpc/success": float(step["success"]), "cost/stage": step["stage_cost"],
            **{f"cost/{p}": step[f"cost_{p}"] for p in ("performance", "computation", "constraint")},
            **step["drawing"].series}
    if "solve_time_s" in step:
        out["mpc/solve_time_ms"] = 1e3 * step["solve_time_s"]
    return {e: float(v) for e, v in out.items()}


@pytest.mark.parametrize("system", ["cart_pendulum", "collision_avoidance"])
def test_every_row_holds_the_value_its_step_gave(cfg, tmp_path, system):
    """Independent of the writer's own enumeration: each step's scalars and drawing, read back,
    are the values of that step (no entity more, none less), geometry at rerun's float32."""
    plant = make_plant(cfg, system)
    steps = _steps(plant, 3, [3 + t for t in range(T)])
    del steps[2]["solve_time_s"]
    scene = plant.recording_scene()
    rows = read_entity_rows(record_episode(tmp_path / "ep.rrd", scene, steps))
    per_step = {e: r for e, r in rows.items() if e != "title" and e not in scene.static and r}
    for step in steps:
        t, scalars, drawing = step["t"], _expected_scalars(scene, step), step["drawing"].drawing
        assert {e for e, r in per_step.items() if t in r} == set(scalars) | set(drawing), t
        for entity, value in scalars.items():
            assert per_step[entity][t] == {"Scalars:scalars": [value]}, (t, entity)
        for entity, primitive in drawing.items():
            for component, field in GEOMETRY[type(primitive)].items():
                got, want = per_step[entity][t][component], getattr(primitive, field)
                if field == "strips":
                    assert len(got) == len(want)
                    for g, w in zip(got, want):
                        np.testing.assert_allclose(g, w, rtol=1e-6, atol=1e-6)
                else:
                    np.testing.assert_allclose(got, np.asarray(want, dtype=float).reshape(-1, 2), rtol=1e-6, atol=1e-6)


def test_the_drawing_follows_the_config(cfg):
    """Pole length and track bounds come from params (a hard-coded 0.25 / 1.5 drifted before)."""
    cp = dataclasses.replace(cfg.cart_pendulum, l=0.4, eta_max=2.2)
    plant = make_plant(dataclasses.replace(cfg, cart_pendulum=cp), "cart_pendulum")
    plant.reset(seed=0)
    x = np.array([0.3, 0.0, 0.5, 0.0])
    frame = plant.recording_frame(x, np.tile(x, (4, 1)), plant.mpc_parameters(3))
    pivot, tip = frame.drawing["world/pole"].strips[0]
    assert np.linalg.norm(tip - pivot) == pytest.approx(2 * 0.4)
    assert tip[0] == pytest.approx(0.3 + 0.8 * np.sin(0.5))
    track = plant.recording_scene().static["world/track"]
    assert isinstance(track, Lines) and np.abs(track.strips[0][:, 0]).max() == pytest.approx(2.2)
    assert frame.series["plant/reference/eta_r"] == plant.reference(0)


def test_names_come_from_the_system(cfg):
    for system, names in (("cart_pendulum", ("eta", "v", "beta", "omega")), ("collision_avoidance", ("px", "py", "theta"))):
        plant = make_plant(cfg, system)
        plant.reset(seed=0)
        scene = plant.recording_scene()
        assert scene.system == system and scene.state_names == names == plant.model.state_names
        assert len(scene.input_names) == plant.model.nu


def test_two_recordings_in_one_process_are_independent(cfg, tmp_path):
    cp, ca = make_plant(cfg, "cart_pendulum"), make_plant(cfg, "collision_avoidance")
    cp_steps = _steps(cp, 0, [3] * T)
    a = record_episode(tmp_path / "a.rrd", cp.recording_scene(), cp_steps[:3])
    ca_steps = _steps(ca, 1, [3] * T)
    b = record_episode(tmp_path / "b.rrd", ca.recording_scene(), ca_steps)
    counts_a, counts_b = read_entity_counts(a), read_entity_counts(b)
    assert counts_a["mpc/N"] == 3 and counts_b["mpc/N"] == T
    assert "world/obstacles/true" not in counts_a and "world/pole" not in counts_b


def test_failed_solve_draws_no_prediction_and_bad_scene_is_an_error(cfg, tmp_path):
    plant = make_plant(cfg, "collision_avoidance")
    plant.reset(seed=1)
    steps = []
    for t in range(T):
        x, P = plant.x.copy(), plant.mpc_parameters(4)
        x_pred = np.full((5, 3), np.nan) if t == 2 else np.tile(x, (5, 1))  # a failed solve: NaN plan
        plant.step(np.array([0.5, 0.0]))
        steps.append({"t": t, "x": x, "N": 4, "drawing": plant.recording_frame(x, x_pred, P)})
    counts = read_entity_counts(record_episode(tmp_path / "f.rrd", plant.recording_scene(), steps))
    assert counts["world/prediction"] == T - 1
    assert counts["world/obstacles/projected"] == T
    assert counts["mpc/N"] == T
    with pytest.raises(TypeError, match="recording_scene"):
        record_episode(tmp_path / "x.rrd", "quadrotor", steps)
    assert not (tmp_path / "x.rrd").exists()
    assert isinstance(plant.recording_scene(), Scene)

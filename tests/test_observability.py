"""Observability: ranks, null spaces, gauges, design folders, and bad requests."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from calib import C1, C3, Geometry, inverse_kinematics, rotation_matrix
from calib.cli import EXIT_USER_ERROR, main
from calib.design import DesignError, design_configurations, uniform_design
from calib.design.folder import load_design, save_design
from calib.estimation.equations import observable_jacobian
from calib.estimation.observability import analyse, centered_rows, known_motions, numerical_rank, observability_indices
from calib.setup.planes import CalibrationSetup, ConstraintPlane, Reachability, default_planes

# Set-up facts (conventions §9, our model): both leave the base position and the turn about the
# table normal unobservable, nothing else. The paper reports 33 for C3: see docs/reproduction.md.
EXPECTED_RANK = {"C1": 35, "C3": 32}
STRUCTURAL = ("W_B1x", "W_B1y", "W_B1z", "B2y")


@pytest.fixture(scope="module")
def machines(design):
    return {"design": design, "perturbed": design.perturbed(77)}


@pytest.fixture(scope="module")
def greedy_designs(machines):
    """The minimal (greedy) designs, C1 and C3 on 3 planes, for both machines."""
    return {
        (name, operator.name): design_configurations(machine, operator, default_planes(operator, 3), rng=1)
        for name, machine in machines.items()
        for operator in (C1, C3)
    }


def _random_reachable_rows(machine, operator, rng, per_plane=250):
    """An independent large random design: rejection sampling on three planes, centred rows."""
    setup = CalibrationSetup()
    reach = Reachability(machine, operator, setup)
    centre = setup.centre(machine, operator)
    blocks, planes = [], []
    for index, (height, tilt) in enumerate([(0.0, (0.0, 0.0)), (80.0, (0.02, 0.0)), (-60.0, (0.0, 0.02))]):
        n = 6000
        angles = np.column_stack([rng.uniform(-0.3, 0.3, (n, 2)), rng.uniform(-0.5, 0.5, n)])
        if operator is C3:
            angles[:, :2] = tilt
        xy = centre + rng.uniform(-240.0, 240.0, (n, 2))
        R = rotation_matrix(angles)
        if operator is C1:
            position = np.column_stack([xy, np.full(n, height)]) - R @ machine.probe_ball
        else:
            balls = np.einsum("nij,mj->nmi", R, machine.indicator_balls)
            position = np.column_stack([xy, np.full(n, height)]) - balls.mean(axis=1)
        poses = np.column_stack([angles, position])
        poses = poses[reach.reachable(poses)][:per_plane]
        assert len(poses) > 30
        blocks.append(observable_jacobian(machine, operator, poses))
        planes.append(np.full(len(poses), index))
    return centered_rows(np.concatenate(blocks), np.concatenate(planes))


@pytest.mark.slow
@pytest.mark.parametrize("machine", ["design", "perturbed"])
@pytest.mark.parametrize("operator", [C1, C3], ids=lambda o: o.name)
def test_rank_and_null_space_match_an_independent_svd(machines, greedy_designs, machine, operator):
    design = greedy_designs[(machine, operator.name)]
    report = design.report
    assert report.rank == EXPECTED_RANK[operator.name]
    assert len(report.unobservable) == len(operator.parameter_names) - report.rank
    readings = [d.reading or "" for d in report.unobservable]
    assert sum("translation of the base" in r for r in readings) == 3
    assert sum("about the table normal" in r for r in readings) == 1
    assert report.gauge.fixed == STRUCTURAL

    geometry = machines[machine]
    rows = _random_reachable_rows(geometry, operator, np.random.default_rng(5))
    rank, singular = numerical_rank(rows)
    assert rank == report.rank
    assert singular[rank] < 1e-10 * singular[0] < singular[rank - 1] * 1e-3  # a clear gap
    # the same null space: every reported direction is annihilated by the random design
    names = operator.parameter_names
    for direction in report.unobservable:
        vector = np.array([direction.weights[n] for n in names])
        assert np.linalg.norm(rows @ vector) < 1e-9 * singular[0]
    # and the known motions are exactly the null space
    motions = np.array([m.direction for m in known_motions(geometry, names)]).T
    _, _, vt = np.linalg.svd(rows)
    null = vt[rank:].T
    np.testing.assert_allclose(np.linalg.svd(null.T @ motions, compute_uv=False), 1.0, atol=1e-8)


def test_turn_about_the_normal_involves_b2y_and_eight_others(greedy_designs):
    """The paper's C1 finding: B2y is tied up with 8 parameters (B3y, B4y, B5y among them)."""
    report = greedy_designs[("design", "C1")].report
    turn = next(d for d in report.unobservable if "table normal" in (d.reading or ""))
    involved = {name for name, weight in turn.weights.items() if abs(weight) > 1e-9}
    assert "B2y" in involved and {"B3y", "B4y", "B5y"} <= involved
    assert len(involved) == 9


@pytest.mark.parametrize("operator", [C1, C3], ids=lambda o: o.name)
def test_gauge_gives_full_column_rank(greedy_designs, operator):
    design = greedy_designs[("perturbed", operator.name)]
    full = design.matrix()
    assert numerical_rank(full)[0] == design.report.rank
    estimated = design.matrix(design.report.estimated)
    assert estimated.shape[1] == design.report.rank
    assert numerical_rank(estimated)[0] == estimated.shape[1]


def test_design_specific_deficiency_is_gauged_automatically(design):
    """C3 with F = [P_x, P_y] on one plane: the paper's 6 configurations and rank 17."""
    minimal = design_configurations(design, C3, [ConstraintPlane(0.0)], free=["px", "py"], rng=0)
    greedy = [s for s in minimal.history if s.phase == "greedy"]
    assert len(greedy) == 6
    assert [s.rank for s in greedy] == [3, 6, 9, 12, 15, 17]
    report = minimal.report
    assert report.rank == 17 and len(report.gauge.fixed) == 36 - 17
    assert report.gauge.fixed[:4] == STRUCTURAL
    assert all("QR with column pivoting" in r for r in report.gauge.reasons[4:])
    estimated = minimal.matrix(report.estimated)
    assert numerical_rank(estimated)[0] == estimated.shape[1] == 17


def test_user_gauge_is_checked(greedy_designs):
    design = greedy_designs[("design", "C1")]
    matrix = design.matrix()
    names = C1.parameter_names
    alternative = analyse(matrix, names, design.machine, fixed=["W_B1x", "W_B1y", "W_B1z", "B3y"])
    assert alternative.gauge.fixed[-1] == "B3y"
    with pytest.raises(ValueError, match="leaves 1 direction"):
        analyse(matrix, names, design.machine, fixed=["W_B1x", "W_B1y", "W_B1z"])
    with pytest.raises(ValueError, match="unknown parameter"):
        analyse(matrix, names, design.machine, fixed=["W_B7x"])


def test_base_redefinition_eq21(design, rng):
    machine = design.perturbed(5)
    turned, angle = machine.with_base_x_toward_b2()
    assert turned.base_joints[1, 1] == 0.0
    assert angle == pytest.approx(np.arctan2(machine.base_joints[1, 1], machine.base_joints[1, 0]))
    # the same physical machine: a pose maps to the same readings and the same heights
    from calib.machine.workspace import sample_poses

    poses = sample_poses(machine, 50, rng)
    c, s = np.cos(-angle), np.sin(-angle)
    turn = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    R = turn @ rotation_matrix(poses[:, :3])
    from calib.machine.rotation import angles_from_matrix

    turned_poses = np.column_stack([angles_from_matrix(R), poses[:, 3:] @ turn.T])
    np.testing.assert_allclose(inverse_kinematics(turned, turned_poses), inverse_kinematics(machine, poses), atol=1e-9)
    np.testing.assert_allclose(C1.observables(turned, turned_poses), C1.observables(machine, poses), atol=1e-9)


def test_observability_indices_formulas():
    matrix = np.diag([4.0, 2.0, 1.0])
    matrix = np.vstack([matrix, np.zeros((1, 3))])
    indices = observability_indices(matrix)
    assert indices.O1 == pytest.approx(2.0 / 2.0)  # (4·2·1)^(1/3) / √4
    assert indices.O2 == pytest.approx(0.25)
    assert indices.O3 == pytest.approx(1.0)
    assert indices.O4 == pytest.approx(0.25)
    assert indices.O5 == pytest.approx(1.0 / 1.75)
    assert indices.condition_number == pytest.approx(4.0)


@pytest.fixture(scope="module")
def small_design(design):
    return design_configurations(design, C3, default_planes(C3, 3), 8, rng=3)


def test_design_fills_every_plane_and_beats_uniform(small_design, design):
    assert np.bincount(small_design.plane_of).tolist() == [8, 8, 8]
    phases = [s.phase for s in small_design.history]
    assert phases[:3] == ["reference"] * 3 and phases[-1] == "augment"
    condition = [s.score for s in small_design.history if s.phase == "augment"]
    assert condition[-1] <= condition[0]
    uniform = uniform_design(design, C3, default_planes(C3, 3), 8, rng=3)
    assert small_design.indices().condition_number < uniform.indices().condition_number


def test_design_is_seeded(design):
    planes = [ConstraintPlane(0.0)]
    first = design_configurations(design, C3, planes, free=["px", "py"], rng=11)
    second = design_configurations(design, C3, planes, free=["px", "py"], rng=11)
    np.testing.assert_array_equal(first.poses, second.poses)


def test_design_folder_round_trip(small_design, tmp_path):
    folder = save_design(small_design, tmp_path / "design")
    assert {p.name for p in folder.iterdir()} == {
        "design.toml",
        "configurations.csv",
        "machine.toml",
        "history.csv",
        "condition-number.png",
    }
    loaded = load_design(folder)
    # complete and the same as the design that was computed: history, gauge and its reasons
    np.testing.assert_equal(
        [dataclasses.astuple(h) for h in loaded.history], [dataclasses.astuple(h) for h in small_design.history]
    )
    assert loaded.report.gauge == small_design.report.gauge
    assert "fixed by the user" not in " ".join(loaded.report.gauge.reasons)
    again = save_design(loaded, tmp_path / "again")
    for name in ("design.toml", "configurations.csv", "machine.toml", "history.csv", "condition-number.png"):
        assert (again / name).read_bytes() == (folder / name).read_bytes(), name
    (folder / "condition-number.png").write_bytes(b"drawn once")  # a copy takes its folder's plot, not a new drawing
    assert (save_design(loaded, tmp_path / "copied") / "condition-number.png").read_bytes() == b"drawn once"
    other = dataclasses.replace(loaded, history=loaded.history[:-1])  # another history: drawn anew, not copied
    assert (save_design(other, tmp_path / "other") / "condition-number.png").read_bytes() != b"drawn once"
    np.testing.assert_array_equal(loaded.poses, small_design.poses)
    np.testing.assert_array_equal(loaded.plane_of, small_design.plane_of)
    np.testing.assert_allclose(loaded.dq, inverse_kinematics(loaded.machine, loaded.poses), atol=1e-12)
    assert loaded.report.rank == small_design.report.rank
    assert loaded.report.gauge.fixed == small_design.report.gauge.fixed
    assert loaded.machine == small_design.machine
    # visiting order: each plane starts at its centre, then nearest neighbour in encoder space
    for plane in range(3):
        dq = loaded.dq[loaded.plane_of == plane]
        reach = Reachability(loaded.machine, C3, loaded.setup)
        assert reach.reachable(loaded.poses[loaded.plane_of == plane]).all()
        for i in range(1, len(dq) - 1):
            remaining = np.linalg.norm(dq[i + 1 :] - dq[i - 1], axis=1)
            assert np.linalg.norm(dq[i] - dq[i - 1]) <= remaining.min() + 1e-9
    assert not list(tmp_path.glob(".design.*"))


def test_predicted_errors(small_design):
    errors = small_design.standard_errors()
    assert set(errors) == set(small_design.report.estimated)
    assert all(0.0 < e < 10.0 for e in errors.values())
    heights = small_design.height_standard_errors()
    assert heights.size > 10 and np.all(heights >= 0.0) and heights.max() < 0.1


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"planes": [ConstraintPlane(-400.0)]}, "table centre is not reachable: encoder targets"),
        ({"setup": CalibrationSetup(table_size=(30.0, 30.0))}, "falls off the 30 × 30 mm table"),
        ({"free": []}, "free vector is empty"),
        ({"free": ["pz"]}, "not free under C3"),
        ({"planes": [ConstraintPlane(0.0, (0.2, 0.0))]}, "outside the indicator travel"),
        (
            {
                "operator": C1,
                "free": ["px", "py"],
                "per_plane": 40,
                "setup": CalibrationSetup(table_size=(60.0, 60.0), min_separation=10.0),
            },
            "reachable set is too small",
        ),
    ],
)
def test_unreachable_requests_fail_clearly(design, kwargs, message):
    arguments = {"planes": [ConstraintPlane(0.0)], "per_plane": None, "operator": C3, **kwargs}
    with pytest.raises(DesignError, match=message):
        design_configurations(
            design,
            arguments.pop("operator"),
            arguments.pop("planes"),
            arguments.pop("per_plane"),
            rng=0,
            **arguments,
        )


def test_cli_observe_json(capsys):
    assert main(["observe", "--constraint", "C3", "--free", "px,py", "--planes", "1", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["rank"] == 17 and data["parameters"] == 36
    assert len(data["unobservable"]) == 19
    assert all(set(v) == set(C3.parameter_names) for v in data["unobservable"])
    assert data["gauge"][:4] == list(STRUCTURAL)
    assert set(data["identifiable"]) <= set(C3.parameter_names)


def test_cli_design_and_errors(capsys, tmp_path):
    out = tmp_path / "d"
    assert main(["design", "--constraint", "C3", "--planes", "2", "--per-plane", "8", "--out", str(out)]) == 0
    assert (out / "configurations.csv").exists() and (out / "condition-number.png").exists()
    captured = capsys.readouterr()
    assert "rank 32 of 36" in captured.out
    assert main(["design", "--constraint", "C3", "--per-plane", "6", "--out", str(out)]) == EXIT_USER_ERROR
    assert "not empty" in capsys.readouterr().err
    assert main(["observe", "--heights", "-400", "--constraint", "C1"]) == EXIT_USER_ERROR
    err = capsys.readouterr().err
    assert "table centre is not reachable" in err and "Traceback" not in err
    assert Geometry.load(out / "machine.toml") == Geometry.load("pmc-design")

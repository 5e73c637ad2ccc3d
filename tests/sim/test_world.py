"""The simulated world: grasping, trajectories, coverage, and the cell's primitives on it."""

from __future__ import annotations

import numpy as np
import pytest

from robot_client.motion import DualArmTrajectory
from robot_client.params import FlingParams, RandomizeParams
from robot_client.sim.cell import SimCell
from robot_client.sim.garments import GARMENT_KINDS, GarmentSpec, build_garment, pattern_area
from robot_client.sim.mesh import GarmentMesh
from robot_client.sim.world import SimWorld, SimWorldConfig, coverage_area, cuff_corners

EDGE = 0.05
# Fabric stretch allowed at rest after any primitive (edge length over rest length).
MAX_STRETCH, MEAN_STRETCH = 1.1, 1.03


def _world(kind: str = "tshirt", seed: int = 0, edge: float = EDGE) -> SimWorld:
    return SimWorld.from_spec(GarmentSpec.for_kind(kind, edge_length_m=edge), seed=seed)


def _stretch(mesh, positions) -> np.ndarray:
    e = mesh.edges()
    rest = np.linalg.norm(mesh.uv[e[:, 1]] - mesh.uv[e[:, 0]], axis=1)
    return np.linalg.norm(positions[e[:, 1]] - positions[e[:, 0]], axis=1) / rest


def _shoulders(world: SimWorld) -> tuple[int, int]:
    left, right = (c.vertex for c in world.mesh.crossings if c.type == "shoulder")
    return left, right


@pytest.fixture(scope="module")
def episode():
    """Randomize, a fling from both shoulders, twice over: the states and their results.

    At the default mesh resolution (4 cm edges, 565 vertices), where a drop crumples the
    shirt below the paper's ncov 0.4 as it does on the real table.
    """
    world = _world(seed=3, edge=0.04)
    sim = SimCell.around(world)
    rng = np.random.default_rng(3)
    params = RandomizeParams(max_repeats=3)
    steps = []
    for _ in range(2):
        randomized = sim.crumple(params, rng)
        steps.append(("randomize", randomized, world.positions))
        flung = sim.fling(vertices=_shoulders(world))
        steps.append(("fling", flung, world.positions))
    return world, steps


@pytest.mark.slow
def test_primitives_keep_the_fabric_sound(episode):
    world, steps = episode
    for name, _, x in steps:
        assert np.isfinite(x).all(), name
        assert x[:, 2].min() >= 0.0, f"{name}: a vertex below the table"
        ratio = _stretch(world.mesh, x)
        assert ratio.max() <= MAX_STRETCH, f"{name}: an edge at {ratio.max():.3f} x rest"
        assert ratio.mean() <= MEAN_STRETCH, name


def test_randomize_crumples_and_a_shoulder_fling_spreads(episode):
    _, steps = episode
    randomized = [r for name, r, _ in steps if name == "randomize"]
    flung = [r for name, r, _ in steps if name == "fling"]
    assert all(r.reached and r.ncov < 0.4 for r in randomized)
    assert all(f.outcome == "ok" for f in flung)
    assert all(f.stretch_reason == "force" for f in flung)  # stopped at 0.8 N
    assert all(f.settled for f in flung)
    # Every shoulder fling spreads the shirt, by 0.1 or more on average; how far one goes
    # varies with how it hung (a shirt hanging folded lengthwise lands folded), the better
    # one leaves it mostly flat. On this seed: 0.35 to 0.60, then 0.33 to 0.72.
    gains = [after.ncov - before.ncov for before, after in zip(randomized, flung, strict=True)]
    assert min(gains) > 0.0
    assert np.mean(gains) > 0.1
    assert max(f.ncov for f in flung) > 0.7


@pytest.mark.slow
def test_the_same_seed_gives_the_same_vertices():
    params = RandomizeParams(max_repeats=1)
    runs = [SimCell.around(_world(seed=5)).crumple(params, np.random.default_rng(5)) for _ in "ab"]
    worlds = []
    for _ in range(2):
        world = _world(seed=5)
        SimCell.around(world).crumple(params)
        worlds.append(world.positions)
    assert runs[0] == runs[1]
    assert np.array_equal(worlds[0], worlds[1])
    other = _world(seed=6)
    SimCell.around(other).crumple(params)
    assert not np.array_equal(worlds[0], other.positions)


@pytest.mark.slow
def test_no_two_randomize_seeds_give_the_same_state_and_a_trial_repeated_varies():
    params = RandomizeParams(max_repeats=1)
    world = _world(edge=0.07)
    sim = SimCell.around(world)
    states = []
    for seed in range(6):
        world.reset_flat()
        sim.crumple(params, np.random.default_rng(seed))
        states.append(world.positions)
        x = states[-1]
        assert np.isfinite(x).all() and x[:, 2].min() >= 0.0
        assert _stretch(world.mesh, x).max() <= MAX_STRETCH
    flat = np.stack([s.ravel() for s in states])
    gaps = np.abs(flat[:, None] - flat[None]).max(axis=2)
    assert gaps[~np.eye(len(states), dtype=bool)].min() > 0.01  # every pair differs by > 1 cm
    # The same grasped point twice: the release's noise makes two different drops.
    drops = []
    for _ in range(2):
        world.reset_flat()
        assert world.grasp("right", world.config.table_center).ok
        start = world.grippers["right"].position
        lift = np.linspace(start, start + np.array([0.0, 0.0, 0.4]), 60)
        world.execute(
            DualArmTrajectory.one_arm("right", lift, world.grippers["left"].position, 0.008)
        )
        world.release("right")
        world.settle(1.0)
        drops.append(world.positions)
    assert not np.allclose(drops[0], drops[1], atol=1e-3)


def test_a_seed_gives_the_same_state_in_a_world_that_has_run_before():
    """Only the seed's draws decide a Randomize state, not what the world simulated before."""
    params = RandomizeParams(max_repeats=1)
    world = _world(edge=0.07)
    sim = SimCell.around(world)
    world.reset_flat()
    sim.crumple(params, np.random.default_rng(0))
    first = world.positions
    world.reset_flat()
    sim.crumple(params, np.random.default_rng(5))
    other = world.positions
    world.reset_flat()
    sim.crumple(params, np.random.default_rng(0))
    assert np.array_equal(world.positions, first)
    assert not np.allclose(other, first, atol=1e-3)
    fresh = _world(edge=0.07)
    fresh.reset_flat()
    SimCell.around(fresh).crumple(params, np.random.default_rng(0))
    assert np.array_equal(fresh.positions, first)


def _mean_fling_ncov(choice: str, seeds, edge: float) -> float:
    world = _world(edge=edge)
    sim = SimCell.around(world)
    values = []
    for seed in seeds:
        world.reset_flat()
        world.rng = np.random.default_rng(seed)
        sim.crumple(RandomizeParams(max_repeats=3), np.random.default_rng(seed))
        x = world.positions
        pair = _shoulders(world) if choice == "shoulders" else cuff_corners(world.mesh)
        result = sim.fling(*sim.graspable(x[pair[0], :2], x[pair[1], :2]))
        assert result.outcome == "ok", result.detail
        values.append(result.ncov)
    return float(np.mean(values))


@pytest.mark.slow
def test_a_shoulder_fling_beats_a_one_sleeve_fling():
    """The top layer at the shoulders against two corners of one cuff, from the same starts.

    The first eight seeds, a coarse mesh (6 cm edges, 259 vertices) and the cell's own
    Grasp&Fling: shoulders 0.67, one sleeve 0.49, the shoulders ahead on seven.
    """
    seeds = range(8)
    shoulders = _mean_fling_ncov("shoulders", seeds, 0.06)
    sleeve = _mean_fling_ncov("one_sleeve", seeds, 0.06)
    assert shoulders > sleeve + 0.05, (shoulders, sleeve)


@pytest.mark.parametrize("kind", GARMENT_KINDS)
def test_a_flat_garment_covers_its_pattern_area(kind):
    spec = GarmentSpec.for_kind(kind, edge_length_m=0.04)
    world = SimWorld.from_spec(spec)
    assert world.coverage() == pytest.approx(pattern_area(spec), rel=0.02)
    assert world.ncov() == pytest.approx(1.0)
    # Neck towards the robot (small y), hem away from it.
    neck = [c.vertex for c in world.mesh.crossings if c.type == "neck_point"]
    hem = [c.vertex for c in world.mesh.crossings if c.type == "bottom_hem"]
    assert world.positions[neck, 1].mean() < world.positions[hem, 1].mean()


def test_coverage_counts_overlaps_once():
    square = np.array([[0.0, 0.0, 0.0], [0.3, 0.0, 0.0], [0.3, 0.2, 0.0], [0.0, 0.2, 0.0]])
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    mesh = GarmentMesh(square, faces, np.zeros(2, int), square[:, :2])
    assert coverage_area(mesh, square, 0.002) == pytest.approx(0.06, rel=0.01)
    # The same square twice, one copy lifted: the union is still one square.
    double = GarmentMesh(
        np.concatenate([square, square + np.array([0.0, 0.0, 0.1])]),
        np.concatenate([faces, faces + 4]),
        np.zeros(4, int),
        np.concatenate([square, square])[:, :2],
    )
    positions = double.rest_positions
    assert coverage_area(double, positions, 0.002) == pytest.approx(0.06, rel=0.01)
    shifted = positions.copy()
    shifted[4:, 0] += 0.15  # half overlapping
    assert coverage_area(double, shifted, 0.002) == pytest.approx(0.09, rel=0.01)


def test_a_gripper_pinching_two_layers_holds_both_and_lets_both_go():
    spec = GarmentSpec.for_kind("tshirt", edge_length_m=0.07)
    world = SimWorld.from_spec(spec, config=SimWorldConfig(grasp_layers=2, grasp_noise_m=0.0))
    x = world.positions
    front = int(np.argmax(x[:, 2]))  # a vertex of the top (front) layer of the flat shirt
    result = world.grasp("left", x[front, :2])
    assert result.ok and x[result.vertex, 2] == pytest.approx(x[:, 2].max())
    held = world.engine.grasped()
    assert len(held) >= 2 and result.vertex in held
    assert x[held, 2].min() < x[result.vertex, 2] - world.engine.collision_distance / 2  # below
    lift = world.grippers["left"].position + np.array([0.0, 0.0, 0.1])
    world.execute(
        DualArmTrajectory(
            dt=0.01,
            left=np.linspace(world.grippers["left"].position, lift, 20),
            right=np.repeat(world.grippers["right"].position[None], 20, axis=0),
        )
    )
    after = world.positions
    assert np.allclose(after[held] - x[held], [0.0, 0.0, 0.1], atol=1e-9)  # all carried
    total = sum(world.engine.grasp_force(v) for v in held)
    assert np.allclose(world.grasp_force("left"), total)
    world.release("left")
    assert world.engine.grasped() == [] and not world.holding("left")
    single = _world(edge=0.07)  # the default pinches the top layer's vertex alone
    assert single.grasp("left", x[front, :2]).ok and single.engine.grasped() == [front]
    with pytest.raises(ValueError, match="grasp_layers"):
        SimWorldConfig(grasp_layers=0)


def test_grasping_takes_the_top_layer_and_reports_failures():
    world = _world(edge=0.07)
    middle = world.config.table_center
    far = middle + np.array([2.0, 0.0])
    result = world.grasp("left", far)
    assert not result.ok and "no fabric" in result.reason
    result = world.grasp("left", middle)
    assert result.ok
    x = world.positions
    assert x[result.vertex, 2] == pytest.approx(x[:, 2].max())  # the front layer, on top
    assert world.holding("left")
    again = world.grasp("left", middle)
    assert not again.ok and "already holds" in again.reason
    right = world.grasp("right", x[result.vertex, :2])
    assert right.ok and right.vertex != result.vertex
    world.release("left")
    world.release("left")  # opening an empty gripper is harmless
    assert not world.holding("left")
    assert np.array_equal(world.grasp_force("left"), np.zeros(3))
    with pytest.raises(ValueError, match="no gripper"):
        world.grasp("middle", middle)
    with pytest.raises(ValueError, match="finite"):
        world.grasp("left", [np.nan, 0.0])


def test_grasping_a_given_vertex():
    world = _world(edge=0.07)
    left, right = _shoulders(world)
    assert world.grasp_vertex("left", left).ok
    assert world.grippers["left"].position == pytest.approx(world.positions[left])
    taken = world.grasp_vertex("right", left)
    assert not taken.ok and "other gripper" in taken.reason
    assert world.grasp_vertex("right", right).ok
    with pytest.raises(ValueError, match="not in the mesh"):
        world.grasp_vertex("right", world.mesh.n_vertices)


def test_a_gripper_closing_in_the_air_holds_nothing():
    world = _world(edge=0.07)
    gripper = world.grippers["left"]
    gripper.position = np.array([*world.config.table_center, 0.2])
    result = world.grasp("left")
    assert not result.ok and "above the fabric" in result.reason
    gripper.position = np.array([*world.config.table_center, 0.0])
    assert world.grasp("left").ok


def test_execute_carries_the_grasped_vertex_and_keeps_time():
    world = _world(edge=0.07)
    grasp = world.grasp("left", world.config.table_center)
    start = world.grippers["left"].position
    right = world.grippers["right"].position
    lift = np.linspace(start, start + np.array([0.0, 0.0, 0.2]), 26)  # 25 cycles of 8 ms
    world.execute(DualArmTrajectory.one_arm("left", lift, right, world.config.cycle_s))
    assert world.time_s == pytest.approx(0.2)  # 80 substeps of 2.5 ms, none lost
    assert world.grippers["left"].position == pytest.approx(lift[-1])
    assert world.positions[grasp.vertex] == pytest.approx(lift[-1])
    weight = world.grasp_force("left")
    assert weight[2] < 0  # the garment hangs on the gripper
    jump = np.stack([lift[-1] + [0.2, 0.0, 0.0], lift[-1] + [0.2, 0.0, 0.0]])
    with pytest.raises(ValueError, match="holds the garment"):
        world.execute(DualArmTrajectory.one_arm("left", jump, right, world.config.cycle_s))


def test_a_fling_whose_grasp_fails_reports_it_and_holds_nothing():
    world = _world(edge=0.07)
    off = (1.15, 0.95)  # on the table, in the right arm's reach, away from the garment
    result = SimCell.around(world).fling(world.config.table_center, off, FlingParams())
    assert result.outcome == "grasp_failure" and "right: no fabric" in result.detail
    assert not world.holding("left") and not world.holding("right")
    # the left gripper let go where it took the flat garment: it lies as it was
    assert result.ncov == pytest.approx(1.0, abs=0.02)


def test_reset_flat_restores_the_reference():
    world = _world(edge=0.07)
    world.grasp("left", world.config.table_center)
    world.hold(0.1)
    world.reset_flat()
    assert not world.holding("left")
    assert np.array_equal(world.positions, world.flat_positions)
    assert world.cov_max == pytest.approx(world.coverage())


def test_flat_positions_are_the_mesh_rest_state_on_the_table():
    mesh = build_garment(GarmentSpec.for_kind("tank", edge_length_m=0.07))
    world = SimWorld.from_spec(GarmentSpec.for_kind("tank", edge_length_m=0.07))
    rest_area = coverage_area(mesh, mesh.rest_positions)
    assert world.cov_max == pytest.approx(rest_area, rel=1e-6)
    centre = (world.flat_positions[:, :2].min(0) + world.flat_positions[:, :2].max(0)) / 2
    assert centre == pytest.approx(world.config.table_center)

"""The simulated cell's devices, alone and composed by ``robot_client.cell.Cell``."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from robot_client.config import CellConfig, build_cell
from robot_client.devices import Arm, Camera, ForceTorqueSensor, Gripper
from robot_client.sim.cell import SimCell
from robot_client.sim.garments import GarmentSpec
from robot_client.sim.mesh import CROSSING_TYPES, SEAM_TYPES
from robot_client.sim.world import SimWorld

OPTIONS = {"edge_length_m": 0.06, "imgsz": 160}


@pytest.fixture()
def sim():
    cell = SimCell(**OPTIONS)
    for arm in (cell.left_arm, cell.right_arm):
        arm.connect()
    for ft in (cell.left_ft, cell.right_ft):
        ft.connect()
    return cell


def test_the_devices_follow_the_protocols(sim):
    assert isinstance(sim.left_arm, Arm) and isinstance(sim.right_arm, Arm)
    assert isinstance(sim.left_gripper, Gripper) and isinstance(sim.right_gripper, Gripper)
    assert isinstance(sim.left_ft, ForceTorqueSensor)
    assert isinstance(sim.right_ft, ForceTorqueSensor)
    assert isinstance(sim.camera, Camera)
    assert sim.left_arm.cycle_s == sim.world.config.cycle_s


def test_an_arm_carries_what_its_gripper_holds_and_the_sensor_feels_it(sim):
    centre = sim.world.config.table_center
    sim.left_arm.stream(np.linspace(sim.left_arm.tool_position(), [*centre, 0.0], 80))
    assert sim.left_arm.tool_position() == pytest.approx([*centre, 0.0])
    sim.left_ft.bias()
    assert sim.left_gripper.grip() and sim.left_gripper.is_holding()
    vertex, offset = sim.world.grippers["left"].vertex, sim.world.grippers["left"].offset
    up = np.array([*centre, 0.3])
    sim.left_arm.stream(np.linspace(sim.left_arm.tool_position(), up, 40))
    # The substep grid may end short of the last sample by under a substep (2.5 ms).
    assert sim.world.positions[vertex] == pytest.approx(up + offset, abs=2e-3)
    wrench = sim.left_ft.read()
    assert wrench.fz < -0.05  # the hanging garment pulls the wrist down
    sim.left_ft.bias()
    assert sim.left_ft.read().force_norm == pytest.approx(0.0, abs=1e-9)
    sim.left_gripper.release()
    assert not sim.left_gripper.is_holding()


def test_a_gripper_closing_in_the_air_holds_nothing(sim):
    above = [*sim.world.config.table_center, 0.3]
    sim.right_arm.stream(np.linspace(sim.right_arm.tool_position(), above, 80))
    assert sim.right_gripper.grip() is False
    assert "above the fabric" in sim.right_gripper.last_grasp.reason


def test_devices_refuse_use_before_they_start():
    cell = SimCell(**OPTIONS)
    with pytest.raises(RuntimeError, match="not connected"):
        cell.left_arm.stream(np.zeros((2, 3)))
    with pytest.raises(RuntimeError, match="not streaming"):
        cell.right_ft.read()
    cell.left_arm.connect()
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        cell.left_arm.stream(np.zeros((4, 2)))


def test_options_are_validated():
    with pytest.raises(ValidationError):
        SimCell(garment="sweater")
    with pytest.raises(ValidationError):
        SimCell(imgsz=4)
    with pytest.raises(ValidationError):
        SimCell(camera="left")


def test_the_calibration_maps_pixels_back_to_the_table(sim):
    calibration = sim.calibration()
    table = np.array([[0.5, 0.4], [0.9, 0.6], [0.7, 0.5]])
    pixels, _ = sim.camera.camera.project(np.column_stack([table, np.zeros(3)]), sim.camera.imgsz)
    back = calibration.pixels_to_table(pixels)
    assert back[:, :2] == pytest.approx(table, abs=1e-4)


def test_capture_ground_truth_and_flat_image(sim):
    image = sim.camera.capture()
    assert image.shape == (160, 160, 3) and image.dtype == np.uint8
    truth = sim.ground_truth()
    assert truth["segments"] and truth["crossings"]
    assert {s["type"] for s in truth["segments"]} <= set(SEAM_TYPES)
    assert {c["type"] for c in truth["crossings"]} <= set(CROSSING_TYPES)
    for s in truth["segments"]:
        assert all(0 <= s[k] <= 160 for k in ("x1", "y1", "x2", "y2"))
    flat = sim.flat_image()
    assert flat.shape == image.shape


@pytest.mark.slow
def test_the_cell_flings_the_simulated_garment_from_image_points():
    config = CellConfig(backend="sim", sim={"options": OPTIONS})
    cell = build_cell(config)
    world = cell.executor
    cell.connect()
    shoulders = [c.vertex for c in world.mesh.crossings if c.type == "shoulder"]
    pixels = cell.calibration.table_to_pixels(world.positions[shoulders, :2])
    outcome = cell.grasp_and_fling(pixels[0], pixels[1])
    assert outcome.outcome == "ok", outcome.detail
    assert outcome.stretch_reason in ("force", "width", "timeout")
    assert not world.holding("left") and not world.holding("right")
    x = world.positions
    assert np.isfinite(x).all() and x[:, 2].min() >= 0.0
    assert cell.capture().shape == (160, 160, 3)
    # A grasp where there is no garment is a grasp failure, not an exception.
    empty = cell.calibration.table_to_pixels(np.array([[0.1, 0.1], [0.2, 0.1]]))
    failed = cell.grasp_and_fling(empty[0], empty[1])
    assert failed.outcome == "grasp_failure"
    cell.close()


def test_the_sim_runs_the_cells_grasp_and_fling_and_can_take_given_vertices():
    world = SimWorld.from_spec(GarmentSpec.for_kind("tshirt", edge_length_m=0.07))
    sim = SimCell.around(world)
    taken = []
    grasp = world.engine.grasp
    world.engine.grasp = lambda v: (taken.append(int(v)), grasp(v))[1]
    shoulders = sorted(
        (c.vertex for c in world.mesh.crossings if c.type == "shoulder"),
        key=lambda v: world.positions[v, 0],
    )
    result = sim.fling(vertices=(shoulders[1], shoulders[0]))
    assert result.outcome == "ok", result.detail
    assert taken == shoulders  # the left gripper the one with the smaller x
    assert result.stretch_reason in ("force", "width", "timeout") and result.settled
    # the cell's own sequence: it retreats home after the release
    assert world.grippers["left"].position == pytest.approx(sim.cell.home_left)
    assert world.grippers["right"].position == pytest.approx(sim.cell.home_right)
    assert not world.holding("left") and not world.holding("right")
    assert result.ncov == pytest.approx(world.ncov())


def test_a_gripper_turns_the_garment_hanging_from_it_alone_before_it_opens(sim):
    world = sim.world
    centre = world.config.table_center
    sim.right_arm.stream(np.linspace(sim.right_arm.tool_position(), [*centre, 0.0], 80))
    assert sim.right_gripper.grip()
    up = np.array([*centre, 0.4])
    sim.right_arm.stream(np.linspace(sim.right_arm.tool_position(), up, 60))
    held = world.positions[world.grippers["right"].vertex].copy()
    before = world.positions.copy()
    sim.right_gripper.rng = np.random.default_rng(0)
    world.config = world.config.model_copy(update={"release_noise_m_s": 0.0})
    sim.right_gripper.next_release_turn = np.pi
    sim.right_gripper.release()
    after = world.positions
    # half a turn about the vertical through the held vertex
    expected = 2 * held[:2] - before[:, :2]
    assert after[:, :2] == pytest.approx(expected, abs=1e-9)
    assert after[:, 2] == pytest.approx(before[:, 2])
    assert sim.right_gripper.next_release_turn is None  # once


def test_the_empty_table_is_the_capture_without_the_garment(sim):
    from service.coverage.metrics import iou
    from service.coverage.segmentation import segment_garment

    table = sim.empty_table_image()
    assert table.shape == (160, 160, 3) and table.dtype == np.uint8
    flat = sim.camera.render(sim.world.flat_positions)
    # another frame of the same camera: the same scene, its own sensor noise
    assert not np.array_equal(table[~flat.mask], flat.image[~flat.mask])
    off = np.abs(table[~flat.mask].astype(int) - flat.image[~flat.mask].astype(int))
    assert np.median(off) <= 3
    # against it, the service's segmentation finds the renderer's garment
    assert iou(segment_garment(flat.image, table), flat.mask) >= 0.95
    crumpled = sim.world.flat_positions.copy()
    crumpled[:, 0] = sim.world.config.table_center[0] + 0.5 * (
        crumpled[:, 0] - sim.world.config.table_center[0]
    )
    crumpled[crumpled[:, 0] > sim.world.config.table_center[0], 2] += 0.05  # a fold on top
    look = sim.camera.render(crumpled)
    assert iou(segment_garment(look.image, table), look.mask) >= 0.95


def test_graspable_moves_too_close_points_apart_to_the_grippers_separation():
    sim = SimCell.around(SimWorld.from_spec(GarmentSpec.for_kind("tshirt", edge_length_m=0.12)))
    least = sim.cell.limits.min_separation_m + 0.005
    a, b = sim.graspable((0.50, 0.40), (0.53, 0.44))  # 5 cm apart
    assert np.linalg.norm(b - a) == pytest.approx(least)
    assert (a + b) / 2 == pytest.approx([0.515, 0.42])
    assert (b - a) / np.linalg.norm(b - a) == pytest.approx([0.6, 0.8])
    far = sim.graspable((0.3, 0.4), (0.7, 0.4))
    assert [p.tolist() for p in far] == [[0.3, 0.4], [0.7, 0.4]]

"""The simulated cell grasps a raised fold where the camera saw it.

After a seeded Randomize, a pixel that sees cloth well above the table maps, through the
table plane's homography, to a table point 30+ mm beside that cloth (the camera is tilted).
The cell, whose calibration holds the camera's pose, comes down along the ray: its wrist
sensor reads the contact where the ray meets the cloth, and the gripper closes there.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import distance_transform_edt

from robot_client.sim.cell import SimCell
from robot_client.sim.garments import GarmentSpec
from robot_client.sim.world import SimWorld


def seen_points(render) -> np.ndarray:
    camera = render.camera
    rays = camera.pixel_rays(render.imgsz)
    along = rays @ camera.rotation()[2]
    return np.asarray(camera.eye) + rays * (render.depth / along)[..., None]


@pytest.fixture(scope="module")
def crumpled():
    world = SimWorld.from_spec(GarmentSpec.for_kind("tshirt", edge_length_m=0.05), seed=3)
    sim = SimCell.around(world, imgsz=320)
    sim.cell.connect()
    sim.crumple(rng=np.random.default_rng(300009))
    render = sim.camera.capture_render()
    return sim, render


def fold_pixel(sim, render):
    """The pixel 15 mm inside the mask, seeing cloth under the hover height, whose table
    point lies farthest from the cloth it sees."""
    cell = sim.cell
    inside = distance_transform_edt(np.pad(render.mask, 1))[1:-1, 1:-1]
    px_per_m = sim.config.imgsz / sim.config.camera_view_width_m
    seen = seen_points(render)
    rows, cols = np.nonzero(
        (inside >= 0.015 * px_per_m) & (seen[..., 2] < 0.8 * cell.approach.clearance_m)
    )
    pixels = np.column_stack([cols, rows]).astype(float)
    table = cell.calibration.pixels_to_table(pixels)
    offset = np.linalg.norm(table - seen[rows, cols, :2], axis=1)
    best = int(np.argmax(offset))
    return pixels[best], seen[rows[best], cols[best]], float(offset[best])


def approach_and_grip(sim, calibration, fold_px, other_px):
    cell, world = sim.cell, sim.world
    x0, v0 = world.positions.copy(), world.engine.velocities.copy()
    homes = {s: world.grippers[s].position.copy() for s in ("left", "right")}
    kept, cell.calibration = cell.calibration, calibration
    try:
        left_t, right_t = cell.table_points(fold_px, other_px)
        fold_t = calibration.pixel_to_table(*fold_px)
        fold_side = "left" if np.allclose(left_t, fold_t) else "right"
        camera = cell.camera_centre()
        if camera is None:
            cell._approach(left_t, right_t)
        else:
            cell._approach_along_rays(camera, left_t, right_t)
        gripper = sim.left_gripper if fold_side == "left" else sim.right_gripper
        gripper.rng = np.random.default_rng(0)
        held = gripper.grip()
        at = world.grippers[fold_side].position.copy()
        vertex = world.grippers[fold_side].vertex
        return held, at, None if vertex is None else world.positions[vertex].copy()
    finally:
        cell.calibration = kept
        for side in ("left", "right"):
            world.release(side, np.random.default_rng(0))
            world.grippers[side].position = homes[side]
        world.engine.set_state(x0, v0)
        world.settle()


def test_a_fold_seen_through_the_tilted_camera_is_grasped_along_the_ray(crumpled):
    sim, render = crumpled
    fold_px, seen, offset = fold_pixel(sim, render)
    assert seen[2] > 0.035  # raised cloth, above the flat garment's two layers
    assert offset > sim.world.grasp_radius_m  # the table point is beyond the capture radius
    # a second pixel for the other arm, far enough along the table
    table = sim.cell.calibration.pixel_to_table(*fold_px)
    other_px = sim.cell.calibration.table_to_pixels([table[:2] + np.array([0.25, 0.0])])[0]
    if table[0] > sim.world.config.table_center[0]:
        other_px = sim.cell.calibration.table_to_pixels([table[:2] - np.array([0.25, 0.0])])[0]
    ray = sim.cell.calibration
    assert ray.camera_pose is not None
    vertical = ray.model_copy(update={"camera_pose": None})

    held, at, vertex = approach_and_grip(sim, ray, fold_px, other_px)
    assert held
    # the gripper stopped on the cloth the camera saw, and holds the fabric there
    assert np.linalg.norm(at[:2] - seen[:2]) < 0.005
    assert at[2] == pytest.approx(seen[2], abs=0.005)
    assert np.linalg.norm(vertex - seen) < sim.world.grasp_radius_m

    _, v_at, _ = approach_and_grip(sim, vertical, fold_px, other_px)
    np.testing.assert_allclose(v_at[:2], table[:2], atol=1e-9)  # straight down to the table
    assert v_at[2] == pytest.approx(0.0)


def test_the_sim_wrist_sensor_reads_contact_with_the_cloth_under_an_empty_gripper(crumpled):
    sim, _ = crumpled
    world = sim.world
    gripper = world.grippers["left"]
    kept = gripper.position.copy()
    try:
        top = int(np.argmax(world.positions[:, 2]))
        xy = world.positions[top, :2]
        surface = world.surface_height(xy)
        assert 0.0 < surface <= world.positions[top, 2] + 1e-9
        gripper.position = np.array([*xy, surface + 0.002])
        assert not world.contact_force("left").any()
        gripper.position = np.array([*xy, surface - 0.001])
        np.testing.assert_allclose(
            world.contact_force("left"), [0, 0, world.config.contact_force_n]
        )
        # off the garment, the table is what the gripper touches
        gripper.position = np.array([0.02, 0.02, 0.0])
        assert world.surface_height([0.02, 0.02]) == 0.0
        assert world.contact_force("left")[2] == world.config.contact_force_n
    finally:
        gripper.position = kept

"""The simulated cell's devices: the ``robot_client.devices`` protocols on one ``SimWorld``.

``SimCell`` builds a world for one garment and exposes the two arms, two grippers, two
wrist F/T sensors and the overhead camera that ``robot_client.cell.Cell`` composes, plus
the world itself as the cell's ``DualArmExecutor``, a calibration derived from the
camera, the ground-truth seams of the current view (for the episode loop's fallback when
no detector is loaded) and a render of the flattened garment (its goal pose). Arm moves
step the physics as the real arms would move the fabric; a gripper closes on the fabric
under it; the F/T sensors read the constraint force at the grasped vertex.
"""

from __future__ import annotations

import time
from dataclasses import asdict, replace

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from robot_client.calibration import Calibration, fit_homography
from robot_client.devices import Wrench
from robot_client.motion import DualArmTrajectory
from robot_client.sim.engine import PbdParams
from robot_client.sim.garments import GarmentKind, GarmentSpec
from robot_client.sim.world import Side, SimWorld, SimWorldConfig


class SimCellConfig(BaseModel):
    """The options of a simulated cell (``sim.options`` of a cell config file)."""

    model_config = ConfigDict(extra="forbid")  # a misspelt option is an error, not a default

    version: int = 1
    garment: GarmentKind = "tshirt"
    size: float = Field(1.0, gt=0.3, le=2.0)
    edge_length_m: float = Field(0.04, gt=0.005, le=0.2)
    seed: int = 0
    imgsz: int = Field(640, ge=16, le=4096)
    camera_height_m: float = Field(1.3, gt=0)
    camera_tilt_deg: float = Field(15.0, ge=0, lt=80)
    camera_view_width_m: float = Field(1.2, gt=0)
    world: SimWorldConfig = SimWorldConfig()
    engine: PbdParams = PbdParams()


class SimArm:
    """An arm whose tool point is one gripper of the world; moving it steps the physics."""

    def __init__(self, world: SimWorld, side: Side) -> None:
        self.world = world
        self.side = side
        self.name = f"sim-{side}-arm"
        self.cycle_s = world.config.cycle_s
        self.connected = False

    @property
    def is_connected(self) -> bool:
        return self.connected

    def connect(self) -> None:
        self.connected = True

    def close(self) -> None:
        self.connected = False

    def _require_connected(self) -> None:
        if not self.connected:
            raise RuntimeError(f"{self.name} is not connected")

    def tool_position(self) -> np.ndarray:
        return self.world.grippers[self.side].position.copy()

    def _other(self) -> np.ndarray:
        other = "right" if self.side == "left" else "left"
        return self.world.grippers[other].position.copy()

    def stream(self, positions: np.ndarray, guard=None) -> None:
        self._require_connected()
        path = np.asarray(positions, dtype=float)
        if path.ndim != 2 or path.shape[1] != 3 or not len(path):
            raise ValueError(f"a streamed path must be (N, 3) with N >= 1, got {path.shape}")
        traj = DualArmTrajectory.one_arm(self.side, path, self._other(), self.cycle_s)
        self.world.execute(traj, guard)

    def halt(self) -> None:
        """A simulated arm stops between calls: nothing is in motion to stop."""


class SimGripper:
    """A gripper that pinches the top fabric under the tool point when it closes."""

    def __init__(self, world: SimWorld, side: Side) -> None:
        self.world = world
        self.side = side
        self.name = f"sim-{side}-gripper"
        self.last_grasp = None

    # The simulated hand holds no session: it is ready from construction on.
    is_connected = True

    def connect(self) -> None:
        """Nothing to open."""

    def close(self) -> None:
        """Nothing to release (the fingers stay as they are)."""

    def release(self) -> None:
        self.world.release(self.side)

    def grip(self) -> bool:
        if self.world.holding(self.side):
            return True
        self.last_grasp = self.world.grasp(self.side)
        return self.last_grasp.ok

    def is_holding(self) -> bool:
        return self.world.holding(self.side)


class SimForceTorqueSensor:
    """A wrist F/T sensor reading the force of the garment on its gripper (no torque)."""

    def __init__(self, world: SimWorld, side: Side) -> None:
        self.world = world
        self.side = side
        self.name = f"sim-{side}-ft"
        self._bias = np.zeros(3)
        self._running = False

    @property
    def is_connected(self) -> bool:
        return self._running

    def connect(self) -> None:
        self._running = True

    def close(self) -> None:
        self._running = False

    def bias(self) -> None:
        self._bias = self.world.grasp_force(self.side)

    def read(self) -> Wrench:
        if not self._running:
            raise RuntimeError(f"{self.name} is not streaming: call connect() first")
        f = self.world.grasp_force(self.side) - self._bias
        return Wrench(float(f[0]), float(f[1]), float(f[2]), 0.0, 0.0, 0.0, time.time())


class SimCamera:
    """The overhead camera: lets the garment settle, then renders it (``render_scene``)."""

    def __init__(self, world: SimWorld, config: SimCellConfig) -> None:
        from robot_client.sim.appearance import sample_appearance
        from robot_client.sim.camera import overhead_camera

        self.world = world
        self.name = "sim-camera"
        self.imgsz = config.imgsz
        centre = tuple(world.config.table_center.tolist())
        self.camera = overhead_camera(
            target_xy=centre,
            height_m=config.camera_height_m,
            tilt_deg=config.camera_tilt_deg,
            view_width_m=config.camera_view_width_m,
        )
        self.appearance = sample_appearance(world.mesh, np.random.default_rng(config.seed), centre)
        self.last_render = None

    # A rendering camera holds no session: it is ready from construction on.
    is_connected = True

    def connect(self) -> None:
        """Nothing to open."""

    def close(self) -> None:
        """Nothing to release."""

    def render(self, positions: np.ndarray):
        from robot_client.sim.render import render_scene

        return render_scene(self.world.mesh, positions, self.camera, self.appearance, self.imgsz)

    def empty_table(self) -> np.ndarray:
        """The table without the garment (see ``SimCell.empty_table_image``)."""
        from robot_client.sim.render import render_scene

        look = replace(self.appearance, noise_seed=self.appearance.noise_seed + 1)
        away = self.world.flat_positions + np.array([1000.0, 1000.0, 0.0])
        return render_scene(self.world.mesh, away, self.camera, look, self.imgsz).image

    def capture(self) -> np.ndarray:
        self.world.settle()
        self.last_render = self.render(self.world.positions)
        return self.last_render.image


class SimCell:
    """The simulated cell's devices on one world (see the module docstring)."""

    def __init__(self, **options) -> None:
        self.config = SimCellConfig(**options)
        c = self.config
        spec = GarmentSpec.for_kind(c.garment, size=c.size, edge_length_m=c.edge_length_m)
        self.world = SimWorld.from_spec(spec, seed=c.seed, engine_params=c.engine, config=c.world)
        self.left_arm, self.right_arm = SimArm(self.world, "left"), SimArm(self.world, "right")
        self.left_gripper = SimGripper(self.world, "left")
        self.right_gripper = SimGripper(self.world, "right")
        self.left_ft = SimForceTorqueSensor(self.world, "left")
        self.right_ft = SimForceTorqueSensor(self.world, "right")
        self.camera = SimCamera(self.world, c)

    def calibration(self) -> Calibration:
        """The pixel → table homography of the camera, fitted on a grid of table points."""
        size = self.world.config.table_size_m
        xs = np.linspace(0.15 * size[0], 0.85 * size[0], 5)
        ys = np.linspace(0.15 * size[1], 0.85 * size[1], 5)
        table = np.array([(x, y) for x in xs for y in ys])
        pixels, _ = self.camera.camera.project(
            np.column_stack([table, np.zeros(len(table))]), self.camera.imgsz
        )
        return fit_homography(pixels, table)

    def ground_truth(self) -> dict:
        """The seams and crossings visible in the latest capture, in the grasp API's shapes."""
        from robot_client.sim.labels import scene_labels

        render = self.camera.last_render
        if render is None:
            self.camera.capture()
            render = self.camera.last_render
        labels = scene_labels(self.world.mesh, self.world.positions, render)
        return {
            "segments": [asdict(s) for s in labels.segments],
            "crossings": [asdict(c) for c in labels.crossings],
        }

    def flat_image(self) -> np.ndarray:
        """A capture of the garment in its flattened reference state (the goal pose)."""
        return self.camera.render(self.world.flat_positions).image

    def empty_table_image(self) -> np.ndarray:
        """A capture of the table with the garment taken away (the cell's background).

        The same camera, look, light, arm shadows and lens as every capture, with sensor
        noise of its own (another frame of the camera); the garment is moved far outside
        the view, so that neither it nor its shadow is in the image.
        """
        return self.camera.empty_table()

"""The simulated cell's devices: the ``robot_client.devices`` protocols on one ``SimWorld``.

``SimCell`` builds a world for one garment (or takes an existing one, ``SimCell.around``)
and exposes the two arms, two grippers, two wrist F/T sensors and the overhead camera that
``robot_client.cell.Cell`` composes, plus the world itself as the cell's
``DualArmExecutor``, a calibration derived from the camera, the ground-truth seams of the
current view (for the episode loop's fallback when no detector is loaded) and a render of
the flattened garment (its goal pose). Arm moves step the physics as the real arms would
move the fabric; a gripper closes on the fabric under it; the F/T sensors read the
constraint force at the grasped vertex, and an empty gripper's contact with what is under it.

The primitives are the real cell's: ``SimCell.cell`` composes a ``Cell`` on these devices,
and ``SimCell.fling`` and ``SimCell.crumple`` run its Grasp&Fling and its Randomize on the
world at table points. What only a simulator can do is done by the devices: a gripper can
be told to take one given vertex at its next grip (a fling from the hidden true shoulders),
and to turn the garment hanging from it about the vertical before it opens (the wrist's
orientation, one of Randomize's sources of variety); the grasp and release noise of
``SimWorldConfig`` are drawn by the grippers.
"""

from __future__ import annotations

import math
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass, replace
from typing import TYPE_CHECKING, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from robot_client.calibration import Calibration, CameraPose, fit_homography
from robot_client.devices import Wrench
from robot_client.motion import DualArmTrajectory
from robot_client.params import FlingParams, RandomizeParams
from robot_client.sim.engine import PbdParams
from robot_client.sim.garments import GarmentKind, GarmentSpec
from robot_client.sim.world import GraspResult, Side, SimWorld, SimWorldConfig

if TYPE_CHECKING:
    from robot_client.cell import Cell
    from robot_client.sim.render import RenderResult


@dataclass(frozen=True)
class RandomizeResult:
    ncov: float
    repeats: int  # drops made
    reached: bool  # ncov fell below the threshold within max_repeats


@dataclass(frozen=True)
class FlingResult:
    """The outcome of one Grasp&Fling, in the step outcomes of the API."""

    outcome: Literal["ok", "grasp_failure", "motion_failure", "release_failure"]
    ncov: float
    detail: str = ""
    stretch_reason: str | None = None
    width_m: float | None = None
    settled: bool = False
    fling_shift_m: tuple[float, float] | None = None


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
    """A gripper that pinches the top fabric under the tool point when it closes.

    It closes ``grasp_noise_m`` off its axis and opens with the release noise of
    ``SimWorldConfig``, both drawn from ``rng`` (the world's own when None). Two sim-only
    affordances act once: ``next_vertex``, the vertex the next grip takes whatever lies
    over it (the gripper stays where it is and holds it at its offset), and
    ``next_release_turn``, an angle by which the garment hanging from this gripper alone
    is turned about the vertical through it before the next opening.
    """

    def __init__(self, world: SimWorld, side: Side) -> None:
        self.world = world
        self.side = side
        self.name = f"sim-{side}-gripper"
        self.last_grasp: GraspResult | None = None
        self.rng: np.random.Generator | None = None
        self.next_vertex: int | None = None
        self.next_release_turn: float | None = None

    # The simulated hand holds no session: it is ready from construction on.
    is_connected = True

    def connect(self) -> None:
        """Nothing to open."""

    def close(self) -> None:
        """Nothing to release (the fingers stay as they are)."""

    def release(self) -> None:
        turn, self.next_release_turn = self.next_release_turn, None
        other: Side = "right" if self.side == "left" else "left"
        if turn is not None and self.world.holding(self.side) and not self.world.holding(other):
            self.world.turn_about_gripper(self.side, turn)
        self.world.release(self.side, self.rng)

    def grip(self) -> bool:
        if self.world.holding(self.side):
            return True
        vertex, self.next_vertex = self.next_vertex, None
        if vertex is None:
            result = self.world.grasp(self.side, rng=self.rng, noise=True)
        else:
            result = self.world.grasp_vertex(self.side, vertex, move=False)
        self.last_grasp = result
        return result.ok

    def is_holding(self) -> bool:
        return self.world.holding(self.side)


class SimForceTorqueSensor:
    """A wrist F/T sensor reading the force of the garment on its gripper, or of the fabric
    or table an empty gripper presses on (``SimWorld.contact_force``); no torque."""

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

    def _force(self) -> np.ndarray:
        return self.world.grasp_force(self.side) + self.world.contact_force(self.side)

    def bias(self) -> None:
        self._bias = self._force()

    def read(self) -> Wrench:
        if not self._running:
            raise RuntimeError(f"{self.name} is not streaming: call connect() first")
        f = self._force() - self._bias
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
        self.last_render: RenderResult | None = None

    # A rendering camera holds no session: it is ready from construction on.
    is_connected = True

    def connect(self) -> None:
        """Nothing to open."""

    def close(self) -> None:
        """Nothing to release."""

    def render(self, positions: np.ndarray) -> RenderResult:
        from robot_client.sim.render import render_scene

        return render_scene(self.world.mesh, positions, self.camera, self.appearance, self.imgsz)

    def empty_table(self) -> np.ndarray:
        """The table without the garment (see ``SimCell.empty_table_image``)."""
        from robot_client.sim.render import render_scene

        look = replace(self.appearance, noise_seed=self.appearance.noise_seed + 1)
        away = self.world.flat_positions + np.array([1000.0, 1000.0, 0.0])
        return render_scene(self.world.mesh, away, self.camera, look, self.imgsz).image

    def capture(self) -> np.ndarray:
        return self.capture_render().image

    def capture_render(self) -> RenderResult:
        """Let the garment settle and render it; the render is kept as ``last_render``."""
        self.world.settle()
        render = self.render(self.world.positions)
        self.last_render = render
        return render


class SimCell:
    """The simulated cell's devices on one world (see the module docstring)."""

    def __init__(self, existing: SimWorld | None = None, /, **options) -> None:
        self.config = SimCellConfig(**options)
        c = self.config
        world = existing
        if world is None:
            spec = GarmentSpec.for_kind(c.garment, size=c.size, edge_length_m=c.edge_length_m)
            world = SimWorld.from_spec(spec, seed=c.seed, engine_params=c.engine, config=c.world)
        self.world = world
        self._cell: Cell | None = None
        self.left_arm, self.right_arm = SimArm(self.world, "left"), SimArm(self.world, "right")
        self.left_gripper = SimGripper(self.world, "left")
        self.right_gripper = SimGripper(self.world, "right")
        self.left_ft = SimForceTorqueSensor(self.world, "left")
        self.right_ft = SimForceTorqueSensor(self.world, "right")
        self.camera = SimCamera(self.world, c)

    def calibration(self) -> Calibration:
        """The pixel → table homography of the camera, fitted on a grid of table points, and
        the camera's pose (so that the cell approaches grasp points along its rays)."""
        size = self.world.config.table_size_m
        xs = np.linspace(0.15 * size[0], 0.85 * size[0], 5)
        ys = np.linspace(0.15 * size[1], 0.85 * size[1], 5)
        table = np.array([(x, y) for x in xs for y in ys])
        pixels, _ = self.camera.camera.project(
            np.column_stack([table, np.zeros(len(table))]), self.camera.imgsz
        )
        calibration = fit_homography(pixels, table)
        return calibration.model_copy(update={"camera_pose": self.camera_pose()})

    def camera_pose(self) -> CameraPose:
        """The simulated camera's pose, exact (as ``fit_table_plane`` would measure it)."""
        camera = self.camera.camera
        rotation = camera.rotation()
        eye = np.asarray(camera.eye, dtype=float)
        t = -rotation @ eye
        return CameraPose(
            rotation=rotation.tolist(),
            translation_m=(float(t[0]), float(t[1]), float(t[2])),
            position_m=(float(eye[0]), float(eye[1]), float(eye[2])),
            rms_reprojection_px=0.0,
        )

    def ground_truth(self) -> dict:
        """The seams and crossings visible in the latest capture, in the grasp API's shapes."""
        from robot_client.sim.labels import scene_labels

        render = self.camera.last_render
        if render is None:
            render = self.camera.capture_render()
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

    @classmethod
    def around(cls, world: SimWorld, **options) -> SimCell:
        """The devices on an existing world (``options``: the camera's, as ``SimCellConfig``;
        its garment, mesh and world options are those of ``world``)."""
        return cls(world, **options)

    # --- the real cell on these devices ------------------------------------------------
    def devices(self) -> dict:
        """The devices and the executor, as ``Cell`` takes them."""
        return {
            "left_arm": self.left_arm,
            "right_arm": self.right_arm,
            "left_gripper": self.left_gripper,
            "right_gripper": self.right_gripper,
            "left_ft": self.left_ft,
            "right_ft": self.right_ft,
            "camera": self.camera,
            "executor": self.world,
        }

    def cell_options(self) -> dict:
        """What the simulator gives a ``Cell`` beside its devices: the ground truth, the
        goal and background images, the settle, and the world's own choices of release
        point (over the table centre) and stretch position (``fling_start_back_m`` behind it)."""
        world = self.world.config
        centre = world.table_center
        return {
            "ground_truth": self.ground_truth,
            "flat_image": self.flat_image,
            "empty_table": self.empty_table_image,
            "settle": self.world.settle,
            "randomize_release_xy": (float(centre[0]), float(centre[1])),
            "fling_start_xy": (float(centre[0]), float(centre[1] - world.fling_start_back_m)),
        }

    @property
    def cell(self) -> Cell:
        """The real ``Cell`` on these devices, connected where the grippers are.

        Its primitive parameters are the world's (``SimWorldConfig.primitives``), its home
        is where the world's grippers wait, the rest are ``Cell``'s defaults.
        """
        if self._cell is None:
            from robot_client.cell import Cell

            world = self.world.config
            centre, half = world.table_center, world.home_spread_m / 2
            cell = Cell(
                **self.devices(),
                calibration=self.calibration(),
                params=world.primitives,
                home_left=(centre[0] - half, centre[1], world.home_height_m),
                home_right=(centre[0] + half, centre[1], world.home_height_m),
                name="sim",
                **self.cell_options(),
            )
            for device in cell.devices:
                device.connect()
            self._cell = cell
        return self._cell

    @contextmanager
    def _primitive_params(self, **update):
        """The cell's primitive parameters with ``update`` (None values left out) for the
        duration of the block, its own again after it."""
        cell = self.cell
        kept = cell.params
        changes = {k: v for k, v in update.items() if v is not None}
        if changes:
            cell.params = kept.model_copy(update=changes)
        try:
            yield
        finally:
            cell.params = kept

    def graspable(self, a_xy, b_xy, margin_m: float = 0.005) -> tuple[np.ndarray, np.ndarray]:
        """Two table points as the cell's grippers can take them: moved apart along their
        line, about their midpoint, to the safety limits' minimum separation (+ ``margin_m``)
        when they lie closer; as they are otherwise. (Two grippers cannot pinch the two
        corners of a narrow cuff; the nearest pair they can take is what a bench means by it.)"""
        a, b = np.asarray(a_xy, float), np.asarray(b_xy, float)
        least = self.cell.limits.min_separation_m + margin_m
        gap = float(np.linalg.norm(b - a))
        if gap >= least:
            return a, b
        middle = (a + b) / 2
        direction = (b - a) / gap if gap > 0 else np.array([1.0, 0.0])
        return middle - direction * least / 2, middle + direction * least / 2

    def fling(
        self,
        left_xy=None,
        right_xy=None,
        params: FlingParams | None = None,
        vertices: tuple[int, int] | None = None,
    ) -> FlingResult:
        """The cell's Grasp&Fling at two table points, or, with ``vertices``, from exactly
        those two vertices (each gripper goes to its vertex's table position and takes that
        vertex, whatever lies over it; the points are then ignored).

        ``params`` replace the world's ``FlingParams`` for this fling. The result carries
        the true ncov after it.
        """
        cell = self.cell
        if vertices is not None:
            x = self.world.positions
            a, b = sorted((int(v) for v in vertices), key=lambda v: x[v, 0])
            self.left_gripper.next_vertex, self.right_gripper.next_vertex = a, b
            left_xy, right_xy = x[a, :2], x[b, :2]
        try:
            with self._primitive_params(fling=params):
                outcome = cell.grasp_and_fling_at(left_xy, right_xy)
        finally:
            self.left_gripper.next_vertex = self.right_gripper.next_vertex = None
        detail = outcome.detail
        if outcome.outcome == "grasp_failure":
            reasons = [
                f"{g.side}: {g.last_grasp.reason}"
                for g in (self.left_gripper, self.right_gripper)
                if g.last_grasp is not None and not g.last_grasp.ok
            ]
            detail = "; ".join([detail, *reasons])
        return FlingResult(
            outcome.outcome,
            self.world.ncov(),
            detail=detail,
            stretch_reason=outcome.stretch_reason,
            width_m=outcome.stretch_width_m,
            settled=outcome.ok and self.world.engine.is_settled(),
            fling_shift_m=outcome.fling_shift_m,
        )

    def crumple(
        self,
        params: RandomizeParams | None = None,
        rng: np.random.Generator | None = None,
        max_tries: int = 100,
    ) -> RandomizeResult:
        """The cell's Randomize at random garment points until ncov < the threshold.

        Each drop grasps a point drawn uniformly from the garment seen from above
        (``SimWorld.random_garment_point``) and varies as a hand-made one does
        (``SimWorldConfig``): the release height by ± ``randomize_height_spread_m`` around
        ``lift_height_m``, the release point by ``randomize_release_spread_m`` around the
        table centre, the garment's turn about the gripper (``randomize_twist``), and the
        grasp's and release's own noise; all drawn from ``rng`` (the world's own by
        default), so that a seed gives one state and two seeds two. A drop whose grasp or
        motion fails is drawn again (at most ``max_tries`` times in all) and not counted.
        At most ``max_repeats`` drops.
        """
        world = self.world
        params = params or world.config.primitives.randomize
        rng = world.rng if rng is None else rng
        grippers = (self.left_gripper, self.right_gripper)
        for g in grippers:
            g.rng = rng
        try:
            with self._primitive_params(randomize=params):
                ncov = world.ncov()
                tries = 0
                for repeat in range(1, params.max_repeats + 1):
                    while True:
                        tries += 1
                        if tries > max_tries:
                            raise RuntimeError(f"Randomize: {max_tries} tries, too many failed")
                        if self._drop(params, rng).ok:
                            break
                    ncov = world.ncov()
                    if ncov < params.ncov_threshold:
                        return RandomizeResult(ncov, repeat, True)
                return RandomizeResult(ncov, params.max_repeats, False)
        finally:
            for g in grippers:
                g.rng = None
                g.next_release_turn = None

    def _drop(self, params: RandomizeParams, rng: np.random.Generator):
        """One Randomize drop at a random garment point, its height, release point and turn
        drawn from ``rng`` in that order (``crumple``)."""
        cfg = self.world.config
        point = self.world.random_garment_point(rng)
        # (drawn only when asked for: with every spread at 0 the drops are those of a cell
        # without them, draw for draw)
        height = params.lift_height_m
        if cfg.randomize_height_spread_m > 0:
            height += rng.uniform(-1, 1) * cfg.randomize_height_spread_m
        release_xy = cfg.table_center
        if cfg.randomize_release_spread_m > 0:
            release_xy = release_xy + rng.normal(0.0, cfg.randomize_release_spread_m, 2)
        grippers = (self.left_gripper, self.right_gripper)
        if cfg.randomize_twist:
            turn = float(rng.uniform(0.0, 2 * math.pi))
            for g in grippers:
                g.next_release_turn = turn
        try:
            return self.cell.randomize_at(point, release_xy=release_xy, lift_height_m=height)
        finally:
            for g in grippers:
                g.next_release_turn = None

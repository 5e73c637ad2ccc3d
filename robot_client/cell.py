"""The dual-arm cell: two arms, two grippers, two wrist sensors, a camera, a calibration.

``Cell`` turns the service's grasp pair (image pixels) into the paper's Grasp&Fling (Sec.
V-A-1: grasp, lift, stretch until 0.8 N on the wrist sensors, quintic fling, lay down,
release) and Randomize (Sec. V-A-2) on whatever devices it was built with: DENSO arms
streamed by ``robot_client.executor.ThreadedExecutor``, or the simulated cell, whose world
executes trajectories itself. Every trajectory passes ``check_plan`` and a start check
before the executor sees it, and the wrist forces are checked before every controller
cycle of it (the executor's guard), so that the arms stop within one cycle of the force
limit. The fling is planned from where the stretch ended; when its stroke or lay-down
would leave a workspace (a garment grasped near the workspace's edge, or stretched along
the fling direction), the stretched garment is first carried by the smallest horizontal
shift that keeps the whole fling ``FlingParams.workspace_margin_m`` inside both workspaces
(centred in the room there is when that is less), so the plan that reaches ``check_plan``
fits rather than being refused; only a fling deeper or wider than the workspaces is.
Grasp&Fling at image points approaches each point along the camera's ray through its pixel
when the calibration holds the camera's pose (``plan_ray_approach``): the descent along the
ray stops when a wrist sensor, zeroed before the approach, feels contact, so the fingers close
on the cloth the camera saw at whatever height it lies (on a fold, the homography's table
point lies beside it); with a calibration without a pose (version 1: the homography alone),
and for table points given as such, the grippers descend vertically onto the table point. A
primitive never raises: it answers a ``StepOutcome`` whose ``outcome`` is one of the step
outcomes of the service's API (``ok``, ``grasp_failure``, ``motion_failure``,
``release_failure``), so that the episode loop can record it.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, Protocol, TypedDict

import numpy as np

from robot_client.calibration import Calibration
from robot_client.devices import Arm, Camera, Device, ForceTorqueSensor, Gripper, Guard, Wrench
from robot_client.executor import halt_quietly
from robot_client.motion import (
    ApproachParams,
    DualArmTrajectory,
    plan_approach,
    plan_fling,
    plan_lift,
    plan_move,
    plan_randomize,
    plan_ray_approach,
    stretch_step,
)
from robot_client.params import PrimitiveParams
from robot_client.safety import (
    SafetyLimits,
    check_force,
    check_plan,
    check_start,
    workspace_shift,
)
from sis_contract.policies import CellOutcome

log = logging.getLogger(__name__)

Outcome = CellOutcome


@dataclass(frozen=True)
class StepOutcome:
    """What a primitive did: the API's step outcome, and why when it is not ``ok``."""

    outcome: Outcome
    detail: str = ""
    left_table: tuple[float, float, float] | None = None
    right_table: tuple[float, float, float] | None = None
    stretch_reason: str | None = None
    stretch_width_m: float | None = None
    fling_shift_m: tuple[float, float] | None = None  # x, y shift before the fling, if any

    @property
    def ok(self) -> bool:
        return self.outcome == "ok"


class _TablePoints(TypedDict, total=False):
    """Where a primitive grasped, as ``StepOutcome`` records it."""

    left_table: tuple[float, float, float]
    right_table: tuple[float, float, float]


def _xyz(p: np.ndarray) -> tuple[float, float, float]:
    return (float(p[0]), float(p[1]), float(p[2]))


class DualArmExecutor(Protocol):
    """Something that moves both tool points along a trajectory sampled at its cycle.

    ``traj`` starts where the tool points are; ``execute`` reaches the following samples
    one per cycle ``traj.dt`` and returns when the last one is reached. ``guard``, when
    given, is called before every cycle; what it raises stops the trajectory there and
    is raised by ``execute``.
    """

    def execute(self, traj: DualArmTrajectory, guard: Guard | None = None) -> None: ...


def _table_point(point) -> np.ndarray:
    """A table point as (x, y, z): an (x, y) is on the table surface (z = 0)."""
    p = np.asarray(point, dtype=float).ravel()
    if p.shape == (2,):
        p = np.append(p, 0.0)
    if p.shape != (3,) or not np.all(np.isfinite(p)):
        raise ValueError(f"a table point is a finite (x, y) or (x, y, z), got {point!r}")
    return p


class _Contact(Exception):
    """A guarded descent stopped: these arms' wrist sensors felt contact."""

    def __init__(self, sides: list[str]) -> None:
        super().__init__(f"contact: {', '.join(sides)}")
        self.sides = sides


class _PhaseFailure(Exception):
    def __init__(self, outcome: Outcome, detail: str) -> None:
        super().__init__(detail)
        self.outcome = outcome
        self.detail = detail


class Cell:
    """The dual-arm cell behind the episode loop (see the module docstring)."""

    def __init__(
        self,
        *,
        left_arm: Arm,
        right_arm: Arm,
        left_gripper: Gripper,
        right_gripper: Gripper,
        left_ft: ForceTorqueSensor,
        right_ft: ForceTorqueSensor,
        camera: Camera,
        calibration: Calibration,
        executor: DualArmExecutor,
        limits: SafetyLimits | None = None,
        params: PrimitiveParams | None = None,
        approach: ApproachParams | None = None,
        home_left=(0.3, 0.0, 0.3),
        home_right=(0.9, 0.0, 0.3),
        randomize_release_xy: tuple[float, float] | None = None,
        fling_start_xy: tuple[float, float] | None = None,
        bias_hold_s: float = 0.3,
        ground_truth: Callable[[], dict] | None = None,
        flat_image: Callable[[], np.ndarray] | None = None,
        empty_table: Callable[[], np.ndarray] | None = None,
        settle: Callable[[float], object] | None = None,
        name: str = "cell",
    ) -> None:
        self.left_arm, self.right_arm = left_arm, right_arm
        self.left_gripper, self.right_gripper = left_gripper, right_gripper
        self.left_ft, self.right_ft = left_ft, right_ft
        self.camera = camera
        self.calibration = calibration
        self.executor = executor
        self.limits = limits or SafetyLimits()
        self.params = params or PrimitiveParams()
        self.approach = approach or ApproachParams()
        self.home_left = np.asarray(home_left, dtype=float)
        self.home_right = np.asarray(home_right, dtype=float)
        self.randomize_release_xy = randomize_release_xy
        self.fling_start_xy = fling_start_xy
        self.bias_hold_s = bias_hold_s
        self.ground_truth = ground_truth
        self.flat_image = flat_image
        self.empty_table = empty_table
        self.settle = settle
        self.name = name
        if not np.isclose(left_arm.cycle_s, right_arm.cycle_s):
            raise ValueError(
                f"both arms must stream at one cycle, got {left_arm.cycle_s} and {right_arm.cycle_s} s"
            )
        self.dt = float(left_arm.cycle_s)

    # --- lifecycle -------------------------------------------------------------------
    @property
    def devices(self) -> list[Device]:
        """Every device, in the order they are connected (and closed in reverse)."""
        return [
            self.left_arm,
            self.right_arm,
            self.left_gripper,
            self.right_gripper,
            self.left_ft,
            self.right_ft,
            self.camera,
        ]

    @property
    def is_connected(self) -> bool:
        return all(device.is_connected for device in self.devices)

    def connect(self) -> None:
        """Connect every device, zero the wrist sensors, open the grippers, go home."""
        for device in self.devices:
            device.connect()
        for ft in (self.left_ft, self.right_ft):
            ft.bias()
        self.left_gripper.release()
        self.right_gripper.release()
        self.move(
            plan_move(
                *self._positions(),
                self.home_left,
                self.home_right,
                self.approach.travel_speed_m_s,
                self.dt,
            )
        )

    def close(self) -> None:
        """Close every device, in reverse order; each is closed even if one fails."""
        for device in reversed(self.devices):
            try:
                device.close()
            except Exception as exc:
                log.warning("%s: closing %s failed: %s", self.name, device.name, exc)

    def __enter__(self) -> Cell:
        self.connect()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def capture(self) -> np.ndarray:
        return self.camera.capture()

    # --- moving safely ---------------------------------------------------------------
    def _positions(self) -> tuple[np.ndarray, np.ndarray]:
        return self.left_arm.tool_position(), self.right_arm.tool_position()

    def check_forces(self) -> None:
        check_force(self.left_ft.name, self.left_ft.read(), self.limits)
        check_force(self.right_ft.name, self.right_ft.read(), self.limits)

    def move(self, traj: DualArmTrajectory, guard: Guard | None = None) -> None:
        """Check ``traj`` whole, then run it with the wrist forces checked before every cycle.

        Raises ``UnsafePlan`` (``ForceAbort`` for the force) before the arms receive the
        refused part: a plan before any of it, a force before the next cycle; the arms are
        halted when a force abort or a device error stops a move. ``guard`` replaces
        ``check_forces`` as the check before every cycle (it must check the forces too).
        """
        check_plan(traj, self.limits)
        left, right = self._positions()
        check_start(self.left_arm.name, left, traj.left[0], self.limits)
        check_start(self.right_arm.name, right, traj.right[0], self.limits)
        guard = guard or self.check_forces
        try:
            guard()
            self.executor.execute(traj, guard)
        except BaseException:
            self.halt()
            raise

    def halt(self) -> None:
        halt_quietly(self.left_arm)
        halt_quietly(self.right_arm)

    # --- primitives ------------------------------------------------------------------
    def table_points(self, left_px, right_px) -> tuple[np.ndarray, np.ndarray]:
        """Grasp pixels → table points, the one with the smaller table x for the left arm."""
        a = self.calibration.pixel_to_table(float(left_px[0]), float(left_px[1]))
        b = self.calibration.pixel_to_table(float(right_px[0]), float(right_px[1]))
        return (a, b) if a[0] <= b[0] else (b, a)

    def camera_centre(self) -> np.ndarray | None:
        """The camera's optical centre in the table frame, None when the calibration has no
        pose (a version-1 calibration: the grippers then descend vertically)."""
        pose = self.calibration.camera_pose
        return None if pose is None else np.asarray(pose.position_m, dtype=float)

    def grasp_and_fling(self, left_px, right_px) -> StepOutcome:
        """Grasp&Fling (paper, Sec. V-A-1) at two image points; never raises.

        Each gripper comes down along the camera's ray through its pixel until it touches
        (``plan_ray_approach``) when the calibration holds the camera's pose, vertically onto
        the pixel's table point otherwise (a version-1 calibration). The outcome records the
        table points of the pixels either way.
        """
        try:
            left_t, right_t = self.table_points(left_px, right_px)
        except Exception as exc:
            return StepOutcome("motion_failure", f"cannot map the grasp pixels to the table: {exc}")
        return self._grasp_and_fling(left_t, right_t, self.camera_centre())

    def grasp_and_fling_at(self, left_table, right_table) -> StepOutcome:
        """Grasp&Fling at two table points ((x, y), or (x, y, z) on the table surface),
        the one with the smaller x for the left arm, each approached vertically; never raises."""
        return self._grasp_and_fling(left_table, right_table, None)

    def _grasp_and_fling(self, left_table, right_table, camera: np.ndarray | None) -> StepOutcome:
        """Grasp&Fling at two table points, along the rays from ``camera`` to them, or
        vertically when it is None."""
        try:
            left_t, right_t = (_table_point(p) for p in (left_table, right_table))
        except ValueError as exc:
            return StepOutcome("motion_failure", str(exc))
        if left_t[0] > right_t[0]:
            left_t, right_t = right_t, left_t
        points: _TablePoints = {"left_table": _xyz(left_t), "right_table": _xyz(right_t)}
        try:
            if camera is None:
                self._phase("motion_failure", "approach", self._approach, left_t, right_t)
            else:
                self._phase(
                    "motion_failure", "approach", self._approach_along_rays, camera, left_t, right_t
                )
            self._phase("grasp_failure", "grasp", self._grasp_both)
            fling = self.params.fling
            self._phase("motion_failure", "lift", self._lift, fling.lift_height_m)
            self._phase("grasp_failure", "lift", self._still_holding)
            self._phase("motion_failure", "carry", self._carry_to_fling_start)
            stretch = self._phase("motion_failure", "stretch", self._stretch)
            shift = self._phase("motion_failure", "fling", self._fling)
            self._phase("release_failure", "release", self._release_both)
            self._phase("motion_failure", "retreat", self._retreat_and_settle)
        except _PhaseFailure as failure:
            self._recover()
            return StepOutcome(failure.outcome, failure.detail, **points)
        return StepOutcome(
            "ok",
            "",
            stretch_reason=stretch.reason,
            stretch_width_m=stretch.width,
            fling_shift_m=(float(shift[0]), float(shift[1])) if np.any(shift) else None,
            **points,
        )

    def randomize(self, grasp_px) -> StepOutcome:
        """Randomize (paper, Sec. V-A-2): grasp one garment point with the nearer arm,
        carry it to the release point ``lift_height_m`` above the table, drop it."""
        try:
            point = self.calibration.pixel_to_table(float(grasp_px[0]), float(grasp_px[1]))
        except Exception as exc:
            return StepOutcome("motion_failure", f"cannot map the grasp pixel to the table: {exc}")
        return self.randomize_at(point)

    def randomize_at(
        self, grasp_table, release_xy=None, lift_height_m: float | None = None
    ) -> StepOutcome:
        """Randomize at a table point ((x, y), or (x, y, z) on the table surface); never raises.

        ``release_xy`` and ``lift_height_m`` replace, for this drop, the cell's release
        point (``randomize_release_xy``) and ``RandomizeParams.lift_height_m``.
        """
        try:
            point = _table_point(grasp_table)
        except ValueError as exc:
            return StepOutcome("motion_failure", str(exc))
        params = self.params.randomize
        if lift_height_m is not None:
            params = params.model_copy(update={"lift_height_m": float(lift_height_m)})
        release = self.randomize_release_xy if release_xy is None else release_xy
        left, right = self._positions()
        use_left = abs(point[0] - left[0]) <= abs(point[0] - right[0])
        side: Literal["left", "right"] = "left" if use_left else "right"
        arm_start, idle = (left, right) if use_left else (right, left)
        gripper = self.left_gripper if use_left else self.right_gripper
        points: _TablePoints = (
            {"left_table": _xyz(point)} if use_left else {"right_table": _xyz(point)}
        )
        try:
            plan = self._phase(
                "motion_failure",
                "plan",
                plan_randomize,
                arm_start,
                point,
                params,
                self.dt,
                self.approach,
                release,
            )
            self._phase(
                "motion_failure",
                "approach",
                lambda: self.move(DualArmTrajectory.one_arm(side, plan.approach, idle, self.dt)),
            )
            self._phase(
                "grasp_failure",
                "grasp",
                lambda: self._require(gripper.grip(), f"{gripper.name} closed on nothing"),
            )
            self._phase(
                "motion_failure",
                "lift",
                lambda: self.move(DualArmTrajectory.one_arm(side, plan.lift, idle, self.dt)),
            )
            self._phase("release_failure", "release", lambda: self._open(gripper))
            self._phase("motion_failure", "retreat", self._retreat_and_settle)
        except _PhaseFailure as failure:
            self._recover()
            return StepOutcome(failure.outcome, failure.detail, **points)
        return StepOutcome("ok", **points)

    # --- phases ----------------------------------------------------------------------
    def _phase(self, outcome: Outcome, name: str, fn, *args):
        try:
            return fn(*args)
        except _PhaseFailure:
            raise
        except Exception as exc:
            log.warning("%s: %s failed: %s", self.name, name, exc)
            raise _PhaseFailure(outcome, f"{name}: {exc}") from exc

    @staticmethod
    def _require(condition: bool, message: str) -> None:
        if not condition:
            raise RuntimeError(message)

    def _approach(self, left_t: np.ndarray, right_t: np.ndarray) -> None:
        self.left_gripper.release()
        self.right_gripper.release()
        self.move(plan_approach(*self._positions(), left_t, right_t, self.approach, self.dt))

    def _approach_along_rays(
        self, camera: np.ndarray, left_t: np.ndarray, right_t: np.ndarray
    ) -> None:
        """Zero the wrist sensors, travel onto the camera's rays over both points, and
        descend along the rays until each gripper touches (``_descend_to_contact``).

        The sensors are zeroed before the travel, with the grippers still and open where
        they start (above the cloth): a hover point inside a heap of cloth then reads
        contact at once, where zeroing at it would hide the contact.
        """
        self.left_gripper.release()
        self.right_gripper.release()
        travel, descent = plan_ray_approach(
            *self._positions(), camera, left_t, right_t, self.approach, self.dt
        )
        check_plan(descent, self.limits)  # refused before the arms travel
        self.left_ft.bias()
        self.right_ft.bias()
        self.move(travel)
        self._descend_to_contact(*descent.end)

    def _descend_to_contact(self, left_end: np.ndarray, right_end: np.ndarray) -> None:
        """Move both grippers in straight lines to their ends, each stopping where its wrist
        force reaches ``ApproachParams.contact_force_n``.

        A guarded move: the force is read before every cycle; when one arm touches, both
        stop, and the other goes on alone from where it stopped. An arm that reaches its end
        untouched stays there. The abort threshold is checked on the same readings.
        """
        ends = {"left": np.asarray(left_end, float), "right": np.asarray(right_end, float)}
        sensors = {"left": self.left_ft, "right": self.right_ft}
        threshold = self.approach.contact_force_n
        while ends:
            pending = set(ends)

            def guard(pending: set[str] = pending) -> None:
                readings: dict[str, Wrench] = {s: ft.read() for s, ft in sensors.items()}
                for side, ft in sensors.items():
                    check_force(ft.name, readings[side], self.limits)
                touching = [
                    s for s in sensors if s in pending and readings[s].force_norm >= threshold
                ]
                if touching:
                    raise _Contact(touching)

            left, right = self._positions()
            traj = plan_move(
                left,
                right,
                ends.get("left", left),
                ends.get("right", right),
                self.approach.descend_speed_m_s,
                self.dt,
            )
            try:
                self.move(traj, guard)
            except _Contact as contact:
                for side in contact.sides:
                    del ends[side]
                continue
            return

    def _grasp_both(self) -> None:
        held_left = self.left_gripper.grip()
        held_right = self.right_gripper.grip()
        empty = [
            g.name
            for g, held in ((self.left_gripper, held_left), (self.right_gripper, held_right))
            if not held
        ]
        self._require(not empty, f"{' and '.join(empty)} closed on nothing")

    def _lift(self, height: float) -> None:
        self.move(plan_lift(*self._positions(), height, self.params, self.dt))

    def _still_holding(self) -> None:
        dropped = [g.name for g in (self.left_gripper, self.right_gripper) if not g.is_holding()]
        self._require(not dropped, f"{' and '.join(dropped)} lost the garment while lifting")

    def _carry_to_fling_start(self) -> None:
        """Carry the lifted garment, grippers as they are, so that their midpoint is over
        ``fling_start_xy`` (room in front for the fling), then hold still for the bias."""
        left, right = self._positions()
        if self.fling_start_xy is not None:
            shift = np.zeros(3)
            shift[:2] = np.asarray(self.fling_start_xy, dtype=float) - (left[:2] + right[:2]) / 2
            speed = self.approach.travel_speed_m_s
            self.move(plan_move(left, right, left + shift, right + shift, speed, self.dt))
            left, right = left + shift, right + shift
        samples = max(2, math.ceil(self.bias_hold_s / self.dt) + 1)
        self.move(DualArmTrajectory.hold(left, right, self.dt, samples))

    def _stretch(self):
        """Closed-loop stretch, one controller cycle per decision (``stretch_step``)."""
        fling = self.params.fling
        # Zero the sensors with the garment hanging: what they read next is the pull.
        self.left_ft.bias()
        self.right_ft.bias()
        left, right = self._positions()
        elapsed = 0.0
        while True:
            wl, wr = self.left_ft.read(), self.right_ft.read()
            check_force(self.left_ft.name, wl, self.limits)
            check_force(self.right_ft.name, wr, self.limits)
            decision = stretch_step(
                left, right, wl.force_norm, wr.force_norm, fling, self.dt, elapsed_s=elapsed
            )
            if not np.allclose(decision.left, left) or not np.allclose(decision.right, right):
                step = DualArmTrajectory(
                    dt=self.dt,
                    left=np.stack([left, decision.left]),
                    right=np.stack([right, decision.right]),
                )
                check_plan(step, self.limits)
                self.executor.execute(step, self.check_forces)
                left, right = decision.left, decision.right
            if decision.done:
                return decision
            elapsed += self.dt

    def _fling(self) -> np.ndarray:
        """The fling from the stretched pose, shifted into the workspaces first if it must be.

        Returns the horizontal shift applied (zero when the fling fits where it starts).
        """
        fling = self.params.fling
        left, right = self._positions()
        plan = plan_fling(left, right, fling, self.dt)
        shift = workspace_shift(plan, self.limits, fling.workspace_margin_m)
        if np.any(shift):
            speed = self.approach.travel_speed_m_s
            self.move(plan_move(left, right, left + shift, right + shift, speed, self.dt))
            plan = plan_fling(*self._positions(), fling, self.dt)
        self.move(plan)
        return shift

    def _open(self, gripper: Gripper) -> None:
        gripper.release()
        self._require(
            not gripper.is_holding(), f"{gripper.name} still holds the garment after opening"
        )

    def _release_both(self) -> None:
        self._open(self.left_gripper)
        self._open(self.right_gripper)

    def _retreat(self) -> None:
        """Up to the hover height, then home, so the camera sees the garment unoccluded."""
        left, right = self._positions()
        lu, ru = left.copy(), right.copy()
        lu[2] = max(self.approach.clearance_m, left[2])
        ru[2] = max(self.approach.clearance_m, right[2])
        speed = self.approach.travel_speed_m_s
        self.move(
            plan_move(left, right, lu, ru, speed, self.dt).concat(
                plan_move(lu, ru, self.home_left, self.home_right, speed, self.dt)
            )
        )

    def _retreat_and_settle(self) -> None:
        """Retreat; then, on a cell that can tell (the simulator), wait for the garment to rest."""
        self._retreat()
        if self.settle is not None:
            self.settle(self.params.fling.settle_timeout_s)

    def _recover(self) -> None:
        """After a failure: stop, let go, and try to get back home; log what else fails."""
        self.halt()
        for gripper in (self.left_gripper, self.right_gripper):
            try:
                gripper.release()
            except Exception as exc:
                log.warning("%s: opening %s failed: %s", self.name, gripper.name, exc)
        try:
            self._retreat()
        except Exception as exc:
            log.warning("%s: retreat after a failure failed: %s", self.name, exc)

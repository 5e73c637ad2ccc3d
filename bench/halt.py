"""How fast ``DensoArm.halt()`` stops the arm, against the fake RC8 over loopback b-CAP.

Three figures, each the median and the worst of ``--repeats`` runs, in milliseconds:

- ``halt during Robot_Move``: a 3 s Robot_Move holds the arm's motion connection; the time
  ``halt()`` takes to return, and from its call to the fake controller's receipt of the
  Robot_Halt (the halt goes out on its own connection, so neither waits for the move);
- ``halt during a stream``: the same while a 3 s trajectory streams in slave mode, and the
  number of slvMove points the controller received after the Robot_Halt;
- ``force limit``: a wrist force over the limit, read by the cell's per-cycle guard while a
  ``Cell`` moves two arms (two fake RC8s): the slvMove points each arm received after the
  reading that crossed the limit.

Run it on an otherwise idle machine (a loaded one delays every thread):

    .venv/bin/python bench/halt.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import contextlib
import statistics
import threading
import time

import numpy as np

from robot_client.calibration import fit_homography
from robot_client.cell import Cell
from robot_client.devices import Wrench
from robot_client.drivers.denso import DensoArm, DensoArmConfig
from robot_client.executor import ThreadedExecutor
from robot_client.fakes.rc8 import FakeRC8
from robot_client.motion import plan_move
from robot_client.safety import ForceAbort, SafetyLimits


def _arm(rc8: FakeRC8, name: str, origin_x: float) -> DensoArm:
    return DensoArm(
        DensoArmConfig(
            name=name,
            host=rc8.host,
            port=rc8.port,
            max_tool_speed_m_s=1.0,
            base_origin_m=(origin_x, -0.2, 0.0),
            base_yaw_deg=90.0,
            figure=5,
        )
    )


def _wait_until(condition, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise TimeoutError("the fake controller did not get there")
        time.sleep(0.001)


def halt_during_move() -> tuple[float, float]:
    with FakeRC8() as rc8, _arm(rc8, "arm", 0.6) as arm:
        rc8.move_duration_s = 3.0
        pose = [arm.pose_for(np.array([0.6, -0.1, 0.3])), "P", "@E"]
        mover = threading.Thread(
            target=lambda: arm.client.robot_move(arm._robot, 1, pose, "", 10.0)
        )
        mover.start()
        _wait_until(lambda: rc8.events_of("move_start"))
        time.sleep(0.2)  # well into the move
        called = time.monotonic()
        arm.halt()
        returned = time.monotonic()
        mover.join()
        (halt,) = rc8.events_of("halt")
        return (returned - called) * 1000, (halt.time - called) * 1000


def halt_during_stream() -> tuple[float, int]:
    with FakeRC8() as rc8, _arm(rc8, "arm", 0.6) as arm:
        points = np.linspace([0.6, -0.1, 0.3], [0.6, 0.1, 0.3], 375)
        errors: list[BaseException] = []

        def stream() -> None:
            try:
                arm.stream(points)
            except BaseException as exc:
                errors.append(exc)

        streamer = threading.Thread(target=stream)
        streamer.start()
        _wait_until(lambda: len(rc8.calls_to("Robot_Execute", "slvMove")) >= 25)
        called = time.monotonic()
        arm.halt()
        returned = time.monotonic()
        streamer.join()
        (halt,) = rc8.calls_to("Robot_Halt")
        after = [c for c in rc8.calls_to("Robot_Execute", "slvMove") if c.time > halt.time]
        return (returned - called) * 1000, len(after)


class _Stub:
    def __init__(self, name: str) -> None:
        self.name, self.is_connected = name, True

    def connect(self) -> None: ...
    def close(self) -> None: ...
    def grip(self) -> bool:
        return True

    def release(self) -> None: ...
    def is_holding(self) -> bool:
        return False

    def capture(self) -> np.ndarray:
        return np.zeros((4, 4, 3), np.uint8)


class _ForceAfter(_Stub):
    """A wrist sensor that reads 40 N once the left controller got ``points`` slvMoves."""

    def __init__(self, name: str, rc8: FakeRC8, points: int) -> None:
        super().__init__(name)
        self.rc8, self.points, self.crossed_at = rc8, points, None

    def bias(self) -> None: ...
    def read(self) -> Wrench:
        over = len(self.rc8.calls_to("Robot_Execute", "slvMove")) >= self.points
        if over and self.crossed_at is None:
            self.crossed_at = time.monotonic()
        return Wrench(0.0, 0.0, 40.0 if over else 0.0, 0.0, 0.0, 0.0)


def force_limit() -> tuple[int, int]:
    with FakeRC8() as left_rc8, FakeRC8() as right_rc8:
        left, right = _arm(left_rc8, "left", 0.3), _arm(right_rc8, "right", 0.9)
        sensor = _ForceAfter("ft-left", left_rc8, points=30)
        calibration = fit_homography(
            [[0, 0], [1, 0], [1, 1], [0, 1]], [[0, 0], [1, 0], [1, 1], [0, 1]]
        )
        cell = Cell(
            left_arm=left,
            right_arm=right,
            left_gripper=_Stub("hand-left"),
            right_gripper=_Stub("hand-right"),
            left_ft=sensor,
            right_ft=_ForceAfter("ft-right", left_rc8, points=10**9),
            camera=_Stub("camera"),
            calibration=calibration,
            executor=ThreadedExecutor(left, right),
            limits=SafetyLimits(),
        )
        for arm in (left, right):
            arm.connect()
        try:
            lp, rp = left.tool_position(), right.tool_position()
            ahead = np.array([0.0, 0.1, 0.0])
            traj = plan_move(lp, rp, lp + ahead, rp + ahead, 0.1, left.cycle_s)
            with contextlib.suppress(ForceAbort):
                cell.move(traj)
            counts = []
            for rc8 in (left_rc8, right_rc8):
                moves = rc8.calls_to("Robot_Execute", "slvMove")
                counts.append(sum(1 for c in moves if c.time > sensor.crossed_at))
            return counts[0], counts[1]
        finally:
            left.close()
            right.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    move = [halt_during_move() for _ in range(args.repeats)]
    returned, received = zip(*move, strict=True)
    print(
        f"halt during a 3 s Robot_Move: returns in {statistics.median(returned):.2f} ms "
        f"(worst {max(returned):.2f}), controller has it after {statistics.median(received):.2f} ms "
        f"(worst {max(received):.2f})"
    )
    stream = [halt_during_stream() for _ in range(args.repeats)]
    returned, after = zip(*stream, strict=True)
    print(
        f"halt during a 3 s stream: returns in {statistics.median(returned):.2f} ms "
        f"(worst {max(returned):.2f}); slvMoves after the halt: at most {max(after)}"
    )
    forces = [force_limit() for _ in range(args.repeats)]
    print(
        "force limit during a Cell move: slvMoves after the crossing reading, "
        f"left at most {max(f[0] for f in forces)}, right at most {max(f[1] for f in forces)}"
    )


if __name__ == "__main__":
    main()

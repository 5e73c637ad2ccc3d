"""``sis-robot``: the robot side's command line.

Each command group lives in its own module with a ``register(subparsers)`` function.
"""

from __future__ import annotations

import argparse
import sys

from sis_contract.cli_help import command_parser
from sis_contract.extras import missing_extra

COMMAND_MODULES = (
    "robot_client.cli.run",  # run
    "robot_client.cli.arm",  # arm joints
    "robot_client.cli.ft",  # ft read
    "robot_client.cli.calibrate",  # calibrate
    "robot_client.cli.fake",  # fake rc8|rdt|gripper
    "robot_client.cli.eval",  # eval
    "robot_client.cli.demonstrate",  # demonstrate
)


def build_parser() -> argparse.ArgumentParser:
    return command_parser("sis-robot", __doc__.splitlines()[0], COMMAND_MODULES)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    args.argv = argv  # the command as typed, for reports that say how they were made
    try:
        return int(args.handler(args) or 0)
    except ModuleNotFoundError as exc:  # an extra not installed: the one line that says which
        line = missing_extra(f"sis-robot {args.command}", exc, usual="robot")
        if line is None:
            raise
        print(line, file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())

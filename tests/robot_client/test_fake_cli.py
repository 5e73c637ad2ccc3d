"""``sis-robot fake rc8|rdt|gripper``: what an operator sees when a fake cannot start.

The fakes serving the drivers is what tests/robot_client/test_dry_run_walkthrough.py runs.
"""

from __future__ import annotations

import socket

import pytest

from robot_client.cli import build_parser, main


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["fake", "rc8", "--port", "0"], "--port must be between 1 and 65535"),
        (["fake", "rc8", "--port", "5007", "--variable", "IO48"], "--variable takes NAME=VALUE"),
        (["fake", "rc8", "--port", "5007", "--variable", "IO48=maybe"], "not true, false or a number"),
        (["fake", "rc8", "--port", "5007", "--joints", "1,2,3"], "--joints takes 6"),
        (["fake", "rdt", "--port", "49152", "--wrench", "1,2"], "--wrench takes 6"),
        (["fake", "gripper", "--port", "70000"], "--port must be between 1 and 65535"),
        (["fake", "gripper", "--port", "1502", "--object-width", "-1"], "--object-width must be >= 0"),
        (["fake", "gripper", "--map", "robotiq-3f"], "no gripper map 'robotiq-3f'"),
        (["fake", "gripper", "--map", "taiyo-egs2-ls-4230"], "no register map or protocol"),
        (["fake", "gripper", "--unit-id", "300"], "--unit-id must be between 1 and 247"),
        (["fake", "rdt", "--http-port", "0"], "--port must be between 1 and 65535"),
    ],
)  # fmt: skip
def test_bad_options_exit_2_with_the_reason(capsys, argv, message):
    assert main(argv) == 2
    assert message in capsys.readouterr().err


@pytest.mark.parametrize("kind, what", [("rc8", "fake RC8"), ("gripper", "fake gripper")])
def test_a_port_in_use_is_said(capsys, kind, what):
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert main(["fake", kind, "--port", str(port)]) == 2
    assert f"error: the {what} did not start on 127.0.0.1:{port}: " in capsys.readouterr().err


def test_the_defaults_are_the_example_cells_ports():
    parser = build_parser()
    assert parser.parse_args(["fake", "rc8"]).port == 5007
    assert parser.parse_args(["fake", "rdt"]).port == 49152
    assert parser.parse_args(["fake", "gripper"]).port == 1502
    with pytest.raises(SystemExit):
        parser.parse_args(["fake", "camera"])

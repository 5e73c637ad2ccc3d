"""``sis-robot fake rc8|rdt|gripper --port P``: the wire-level peers of a cell, for a dry run.

Each starts one fake device on 127.0.0.1 and serves until Ctrl-C (or SIGTERM): ``rc8`` a
DENSO RC8 controller over b-CAP (``robot_client.fakes.rc8``: handles, TakeArm, motor,
slave mode, the hand I/O variables), ``rdt`` an ATI sensor over RDT/UDP
(``robot_client.fakes.rdt``, streaming a constant wrench, with its calibration page on
the same port number over TCP, in the units it is told), ``gripper`` a Modbus gripper
speaking one register map (``robot_client.fakes.gripper``: the generic map, or a
Robotiq 2F-85/140's, over Modbus TCP or RTU framing). They listen on the loopback
address only. A cell file that points its drivers at them runs
``sis-robot arm joints``, ``sis-robot ft read`` and ``sis-robot run`` before any arm is
wired (README, "The robot side").
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading

HOST = "127.0.0.1"
# The hand I/O of denso-cell.example.toml: close IO64, open IO65, holding IO48 (on: every
# grasp holds the garment).
DEFAULT_VARIABLES = ("IO48=true", "IO64=false", "IO65=false")


def register(subparsers: argparse._SubParsersAction) -> None:
    fake = subparsers.add_parser(
        "fake", help="start a fake device (RC8, ATI sensor, Modbus gripper) on 127.0.0.1"
    )
    kinds = fake.add_subparsers(dest="fake_kind", required=True)

    rc8 = kinds.add_parser("rc8", help="a DENSO RC8 controller over b-CAP (TCP)")
    rc8.add_argument("--port", type=int, default=5007, help="b-CAP TCP port")
    rc8.add_argument(
        "--variable",
        action="append",
        metavar="NAME=VALUE",
        help="an I/O variable and its value (true, false or a number); repeat for more "
        f"(default: {' '.join(DEFAULT_VARIABLES)})",
    )
    rc8.add_argument(
        "--joints",
        default="0,0,90,0,90,0",
        help="the arm's joint angles at start, degrees, comma-separated",
    )
    rc8.set_defaults(handler=_rc8)

    rdt = kinds.add_parser("rdt", help="an ATI force/torque sensor over RDT (UDP)")
    rdt.add_argument("--port", type=int, default=49152, help="RDT UDP port")
    rdt.add_argument(
        "--wrench",
        default="0,0,-1.5,0,0,0",
        help="the constant wrench it streams: Fx,Fy,Fz (N), Tx,Ty,Tz (N·m)",
    )
    rdt.add_argument(
        "--http-port",
        type=int,
        help="TCP port of its calibration page, netftapi2.xml (default: the --port number)",
    )
    rdt.add_argument(
        "--counts-per-force", type=float, default=1_000_000.0, help="counts per force unit"
    )
    rdt.add_argument(
        "--counts-per-torque", type=float, default=1_000_000.0, help="counts per torque unit"
    )
    rdt.add_argument("--force-unit", default="N", help="the unit it is configured for (lbf, ...)")
    rdt.add_argument("--torque-unit", default="Nm", help="likewise for torque (lbf-in, ...)")
    rdt.add_argument("--rate", type=float, default=500.0, help="records per second")
    rdt.set_defaults(handler=_rdt)

    gripper = kinds.add_parser("gripper", help="an electric gripper over Modbus")
    gripper.add_argument("--port", type=int, default=1502, help="Modbus TCP port")
    gripper.add_argument(
        "--map",
        default="generic",
        help="the register map it speaks: generic, robotiq-2f-85, robotiq-2f-140",
    )
    gripper.add_argument(
        "--framing",
        choices=["tcp", "rtu"],
        default="tcp",
        help="Modbus TCP (MBAP), or RTU frames as a serial gateway carries them",
    )
    gripper.add_argument(
        "--unit-id", type=int, help="the only unit id it answers (default: the map's: 1, Robotiq 9)"
    )
    gripper.add_argument(
        "--object-width",
        type=float,
        default=0.004,
        help="width of what the fingers close on, metres (0: nothing, a grasp failure)",
    )
    gripper.set_defaults(handler=_gripper)


def _floats(text: str, n: int, what: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != n:
        raise ValueError(f"{what} takes {n} comma-separated numbers, got {text!r}")
    return values


def _variable(text: str) -> tuple[str, object]:
    name, sep, raw = text.partition("=")
    if not sep or not name.strip():
        raise ValueError(f"--variable takes NAME=VALUE, got {text!r}")
    value = raw.strip().lower()
    if value in ("true", "on", "1"):
        return name.strip(), True
    if value in ("false", "off", "0"):
        return name.strip(), False
    try:
        return name.strip(), float(raw) if "." in raw else int(raw)
    except ValueError:
        raise ValueError(f"--variable {name}: {raw!r} is not true, false or a number") from None


def _check_port(port: int) -> None:
    if not 1 <= port <= 65535:
        raise ValueError(f"--port must be between 1 and 65535, got {port}")


def serve_until_stopped(what: str, stop) -> int:
    """Block until Ctrl-C or SIGTERM, then ``stop()``."""
    done = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda *_: done.set())
    print(f"{what}; Ctrl-C to stop", flush=True)
    try:
        while not done.wait(0.5):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
        stop()
    return 0


def _fail(exc: Exception) -> int:
    print(f"error: {exc}", file=sys.stderr)
    return 2


def _rc8(args: argparse.Namespace) -> int:
    from robot_client.fakes.rc8 import FakeRC8

    try:
        _check_port(args.port)
        variables = dict(_variable(v) for v in (args.variable or DEFAULT_VARIABLES))
        joints = _floats(args.joints, 6, "--joints")
        fake = FakeRC8(joints=tuple(joints), variables=variables, port=args.port).start()
    except (ValueError, OSError) as exc:
        return _fail(exc)
    names = ", ".join(f"{k}={v}" for k, v in variables.items())
    return serve_until_stopped(
        f"fake RC8 (b-CAP) on {HOST}:{args.port}, variables {names}", fake.stop
    )


def _rdt(args: argparse.Namespace) -> int:
    from robot_client.devices import Wrench
    from robot_client.fakes.rdt import FakeRdtSensor

    try:
        _check_port(args.port)
        wrench = Wrench(*_floats(args.wrench, 6, "--wrench"))
        if args.http_port is not None:
            _check_port(args.http_port)
        fake = FakeRdtSensor(
            wrench,
            counts_per_force=args.counts_per_force,
            counts_per_torque=args.counts_per_torque,
            force_unit=args.force_unit,
            torque_unit=args.torque_unit,
            rate_hz=args.rate,
            host=HOST,
            port=args.port,
            http_port=args.http_port,
        ).start()
    except (ValueError, OSError) as exc:
        return _fail(exc)
    http = fake.http_address[1]
    return serve_until_stopped(
        f"fake ATI sensor (RDT) on {HOST}:{args.port} udp, calibration "
        f"http://{HOST}:{http}/netftapi2.xml ({args.force_unit}, {args.torque_unit})",
        fake.close,
    )


def _gripper(args: argparse.Namespace) -> int:
    from robot_client.fakes.gripper import FakeModbusGripper

    try:
        _check_port(args.port)
        if args.object_width < 0:
            raise ValueError(f"--object-width must be >= 0, got {args.object_width}")
        if args.unit_id is not None and not 0 < args.unit_id <= 247:
            raise ValueError(f"--unit-id must be between 1 and 247, got {args.unit_id}")
        fake = FakeModbusGripper(
            args.map,
            host=HOST,
            port=args.port,
            unit_id=args.unit_id,
            framing=args.framing,
            object_width_m=args.object_width or None,
        ).start()
    except (ValueError, OSError) as exc:
        return _fail(exc)
    framing = "Modbus TCP" if args.framing == "tcp" else "Modbus RTU framing over TCP"
    return serve_until_stopped(
        f"fake gripper ({fake.map.model}, {framing}, unit {fake.unit_id}) on {HOST}:{args.port}",
        fake.stop,
    )

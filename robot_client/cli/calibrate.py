"""``sis-robot calibrate``: fit and check the pixel → table homography.

``calibrate --points MARKERS --out CALIBRATION`` fits a homography to marker
correspondences (JSON or CSV) and writes the calibration file. ``calibrate --image
OVERHEAD.png`` finds the markers in an overhead image instead: a checkerboard laid on the
table (``--checkerboard 9x6 --square-mm 40 --origin X,Y``) or ArUco markers at surveyed
positions (``--aruco positions.json``); the fit reports its reprojection error on the
table (mm) and in the image (px). ``calibrate check``
reports a calibration's error, on its own markers or on held-out ones, and maps pixels.
Both exit 1 when the error is over ``--max-error-mm``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from robot_client.calibration import ARUCO_DICTIONARIES


def register(subparsers) -> None:
    formatter = argparse.ArgumentDefaultsHelpFormatter
    parser = subparsers.add_parser(
        "calibrate", help="fit the camera → table homography", formatter_class=formatter
    )
    parser.add_argument(
        "--points", type=Path, help="marker correspondences (.json or .csv: u,v,x,y)"
    )
    parser.add_argument(
        "--image", type=Path, help="an overhead image of the table markers (instead of --points)"
    )
    parser.add_argument(
        "--checkerboard",
        metavar="COLSxROWS",
        help="with --image: a checkerboard of this many inner corners (e.g. 9x6)",
    )
    parser.add_argument(
        "--square-mm", type=float, default=40.0, help="the checkerboard's square side, mm"
    )
    parser.add_argument(
        "--origin",
        default="0,0",
        help="table x,y (m) of the checkerboard corner nearest the image's top-left",
    )
    parser.add_argument(
        "--rows-toward",
        choices=("+y", "-y"),
        default="-y",
        help="table direction of the checkerboard's rows going down the image (a row runs +x)",
    )
    parser.add_argument(
        "--aruco",
        type=Path,
        metavar="POSITIONS",
        help='with --image: ArUco markers, their centres on the table in a JSON {"ID": [x, y]}',
    )
    parser.add_argument(
        "--dictionary",
        default="DICT_4X4_50",
        choices=ARUCO_DICTIONARIES,
        help="the ArUco markers' dictionary",
    )
    parser.add_argument(
        "--save-points", type=Path, help="write the markers found in --image as a CSV (u,v,x,y)"
    )
    parser.add_argument("--out", type=Path, help="calibration file to write")
    parser.add_argument("--table-z", type=float, default=0.0, help="table surface height, m")
    parser.add_argument("--max-error-mm", type=float, default=5.0, help="fail above this RMS error")
    parser.set_defaults(handler=fit)
    sub = parser.add_subparsers(dest="calibrate_command")
    check_parser = sub.add_parser(
        "check", help="report a calibration's error and map pixels", formatter_class=formatter
    )
    check_parser.add_argument(
        "--calibration", type=Path, required=True, help="a file written by calibrate --out"
    )
    check_parser.add_argument(
        "--points", type=Path, help="held-out markers to measure the error on"
    )
    check_parser.add_argument(
        "--pixel", type=float, nargs=2, action="append", metavar=("X", "Y"), help="map a pixel"
    )
    check_parser.add_argument(
        "--max-error-mm", type=float, default=5.0, help="fail above this RMS error"
    )
    check_parser.set_defaults(handler=check)


def markers_from_image(args: argparse.Namespace):
    """The marker correspondences found in ``--image`` (checkerboard or ArUco)."""
    from robot_client import calibration as cal

    gray = cal.read_image(args.image)
    if args.checkerboard:
        try:
            cols, rows = (int(v) for v in args.checkerboard.lower().split("x"))
            origin = tuple(float(v) for v in args.origin.split(","))
            if len(origin) != 2:
                raise ValueError
        except ValueError:
            raise cal.CalibrationError(
                f"--checkerboard takes COLSxROWS (e.g. 9x6) and --origin X,Y, got "
                f"{args.checkerboard!r} and {args.origin!r}"
            ) from None
        pixels = cal.find_checkerboard(gray, (cols, rows))
        table = cal.checkerboard_table_points(
            (cols, rows), args.square_mm / 1000.0, origin, args.rows_toward
        )
        points = [
            cal.MarkerPoint(pixel=tuple(p), table=tuple(t))
            for p, t in zip(pixels.tolist(), table.tolist(), strict=True)
        ]
        return cal.MarkerPoints(points=points), "checkerboard"
    positions = cal.load_aruco_positions(args.aruco)
    return cal.aruco_markers(cal.find_aruco(gray, args.dictionary), positions), "aruco"


def fit(args: argparse.Namespace) -> int:
    from robot_client.calibration import (
        CalibrationError,
        fit_homography,
        load_markers,
        pixel_reprojection_errors,
    )

    sources = [args.points is not None, args.image is not None]
    if sum(sources) != 1 or args.out is None:
        print(
            "error: calibrate needs --out FILE and either --points FILE or --image FILE "
            "(or: calibrate check)",
            file=sys.stderr,
        )
        return 2
    if args.image is not None and bool(args.checkerboard) == (args.aruco is not None):
        print(
            "error: --image needs either --checkerboard COLSxROWS or --aruco POSITIONS",
            file=sys.stderr,
        )
        return 2
    source = "points"
    try:
        if args.image is not None:
            markers, source = markers_from_image(args)
        else:
            markers = load_markers(args.points)
        pixels, table = markers.arrays()
        calibration = fit_homography(pixels, table, table_z_m=args.table_z)
    except CalibrationError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    calibration.save(args.out)
    if args.save_points is not None:
        lines = ["u,v,x,y"] + [
            f"{u:.3f},{v:.3f},{x:.5f},{y:.5f}"
            for (u, v), (x, y) in zip(pixels.tolist(), table.tolist(), strict=True)
        ]
        args.save_points.write_text("\n".join(lines) + "\n")
    px = pixel_reprojection_errors(calibration, pixels, table)
    report = {
        "out": str(args.out),
        "markers": source,
        "n_points": calibration.n_points,
        "rms_error_mm": round(calibration.rms_error_m * 1000, 3),
        "max_error_mm": round(calibration.max_error_m * 1000, 3),
        "rms_error_px": round(float((px**2).mean() ** 0.5), 3),
        "max_error_px": round(float(px.max()), 3),
    }
    print(json.dumps(report))
    return _verdict(calibration.rms_error_m, args.max_error_mm)


def check(args: argparse.Namespace) -> int:
    from robot_client.calibration import (
        Calibration,
        CalibrationError,
        load_markers,
        reprojection_errors,
    )

    try:
        calibration = Calibration.load(args.calibration)
        rms = calibration.rms_error_m
        report: dict = {"n_points": calibration.n_points, "source": "fitted markers"}
        if args.points is not None:
            pixels, table = load_markers(args.points).arrays()
            errors = reprojection_errors(calibration, pixels, table)
            rms = float((errors**2).mean() ** 0.5)
            report = {"n_points": len(errors), "source": str(args.points)}
            report["max_error_mm"] = round(float(errors.max()) * 1000, 3)
    except CalibrationError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    report["rms_error_mm"] = round(rms * 1000, 3)
    if args.pixel:
        report["table"] = [
            calibration.pixel_to_table(x, y).round(5).tolist() for x, y in args.pixel
        ]
    print(json.dumps(report))
    return _verdict(rms, args.max_error_mm)


def _verdict(rms_error_m: float, max_error_mm: float) -> int:
    if rms_error_m * 1000 > max_error_mm:
        print(
            f"error: RMS reprojection error {rms_error_m * 1000:.2f} mm is over {max_error_mm} mm",
            file=sys.stderr,
        )
        return 1
    return 0

"""``sis-robot calibrate --image``: table markers found in an overhead image.

The images are made here: a checkerboard or ArUco markers drawn on a table plane, seen
through a known homography (a camera looking down at a slant), blurred and noised a
little. The calibration found in the image must map pixels to the table positions the
markers were drawn at, to a fraction of a millimetre.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from robot_client.calibration import (
    Calibration,
    CalibrationError,
    aruco_markers,
    find_aruco,
    find_checkerboard,
)
from robot_client.cli import main

PX_PER_M = 1000.0  # the drawn table: 1 px = 1 mm
# table (x right, y away from the robots, metres) -> table canvas pixels: y up becomes down
TABLE_TO_CANVAS = np.array([[PX_PER_M, 0, 0], [0, -PX_PER_M, 700.0], [0, 0, 1]])
# canvas -> camera image: a slanted, slightly rotated view
CANVAS_TO_IMAGE = cv2.getPerspectiveTransform(
    np.float32([[0, 0], [1000, 0], [1000, 700], [0, 700]]),
    np.float32([[70, 40], [1210, 90], [1150, 900], [110, 860]]),
)
IMAGE_SIZE = (1280, 960)


def camera(canvas: np.ndarray, seed: int = 0) -> np.ndarray:
    image = cv2.warpPerspective(canvas, CANVAS_TO_IMAGE, IMAGE_SIZE, borderValue=200)
    image = cv2.GaussianBlur(image, (3, 3), 0.8)
    noise = np.random.default_rng(seed).normal(0, 3, image.shape)
    return np.clip(image + noise, 0, 255).astype(np.uint8)


def table_to_image(points: np.ndarray) -> np.ndarray:
    h = CANVAS_TO_IMAGE @ TABLE_TO_CANVAS
    p = np.c_[points, np.ones(len(points))] @ h.T
    return p[:, :2] / p[:, 2:]


def checkerboard_scene(cols=9, rows=6, square_m=0.05, origin=(0.2, 0.6)) -> np.ndarray:
    """A board of (cols+1)×(rows+1) squares whose top-left inner corner is at ``origin``."""
    canvas = np.full((700, 1000), 200, np.uint8)
    side = square_m * PX_PER_M
    x0 = origin[0] * PX_PER_M - side
    y0 = 700 - origin[1] * PX_PER_M - side
    cv2.rectangle(canvas, (int(x0 - 20), int(y0 - 20)), (int(x0 + (cols + 1) * side + 20), int(y0 + (rows + 1) * side + 20)), 255, -1)  # fmt: skip
    for r in range(rows + 1):
        for c in range(cols + 1):
            if (r + c) % 2 == 0:
                p0 = (round(x0 + c * side), round(y0 + r * side))
                p1 = (round(x0 + (c + 1) * side), round(y0 + (r + 1) * side))
                cv2.rectangle(canvas, p0, p1, 0, -1)
    return canvas


ARUCO_TABLE = {0: (0.15, 0.10), 1: (0.85, 0.12), 2: (0.82, 0.60), 3: (0.18, 0.58), 7: (0.50, 0.35)}


def aruco_scene(ids=ARUCO_TABLE) -> np.ndarray:
    canvas = np.full((700, 1000), 255, np.uint8)
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    side = 80
    for marker_id, (x, y) in ids.items():
        marker = cv2.aruco.generateImageMarker(dictionary, marker_id, side)
        cx, cy = round(x * PX_PER_M), round(700 - y * PX_PER_M)
        canvas[cy - side // 2 : cy + side // 2, cx - side // 2 : cx + side // 2] = marker
    return canvas


def test_checkerboard_corners_are_found_in_table_order():
    image = camera(checkerboard_scene())
    corners = find_checkerboard(image, (9, 6))
    assert corners.shape == (54, 2)
    j, i = np.meshgrid(np.arange(9), np.arange(6))
    table = np.stack([0.2 + 0.05 * j.ravel(), 0.6 - 0.05 * i.ravel()], axis=1)
    assert np.abs(corners - table_to_image(table)).max() < 1.0  # pixels


def test_a_board_seen_turned_round_keeps_its_order():
    image = cv2.rotate(camera(checkerboard_scene()), cv2.ROTATE_180)
    corners = find_checkerboard(image, (9, 6))
    assert corners[0].sum() < corners[-1].sum()  # starts top-left
    assert corners[1][0] > corners[0][0]  # a row runs toward larger x


def test_calibrate_from_a_checkerboard_image(tmp_path, capsys):
    path = tmp_path / "overhead.png"
    cv2.imwrite(str(path), camera(checkerboard_scene()))
    out, points = tmp_path / "calibration.json", tmp_path / "found.csv"
    code = main(
        ["calibrate", "--image", str(path), "--checkerboard", "9x6", "--square-mm", "50",
         "--origin", "0.2,0.6", "--out", str(out), "--save-points", str(points)]
    )  # fmt: skip
    report = json.loads(capsys.readouterr().out)
    assert code == 0
    assert report["markers"] == "checkerboard" and report["n_points"] == 54
    assert report["rms_error_mm"] < 0.5 and report["rms_error_px"] < 0.5
    calibration = Calibration.load(out)
    # a pixel the markers did not cover maps to where the table is
    far = np.array([[0.9, 0.15]])
    np.testing.assert_allclose(calibration.pixels_to_table(table_to_image(far)), far, atol=0.002)
    assert points.read_text().splitlines()[0] == "u,v,x,y"
    assert len(points.read_text().splitlines()) == 55


def test_calibrate_from_aruco_markers(tmp_path, capsys):
    path = tmp_path / "overhead.png"
    cv2.imwrite(str(path), camera(aruco_scene()))
    positions = tmp_path / "positions.json"
    surveyed = {**ARUCO_TABLE, 9: (0.5, 0.65)}  # id 9 is not on the table
    positions.write_text(json.dumps({str(k): v for k, v in surveyed.items()}))
    out = tmp_path / "calibration.json"
    code = main(["calibrate", "--image", str(path), "--aruco", str(positions), "--out", str(out)])
    report = json.loads(capsys.readouterr().out)
    assert code == 0
    assert report["markers"] == "aruco" and report["n_points"] == 5
    assert report["rms_error_mm"] < 1.0
    calibration = Calibration.load(out)
    centre = np.array([[0.5, 0.35]])
    np.testing.assert_allclose(
        calibration.pixels_to_table(table_to_image(centre)), centre, atol=0.002
    )


def test_too_few_markers_or_no_board_is_a_clear_error(tmp_path, capsys):
    few = {k: ARUCO_TABLE[k] for k in (0, 1, 2)}
    found = find_aruco(camera(aruco_scene(few)))
    assert sorted(found) == [0, 1, 2]
    with pytest.raises(CalibrationError, match=r"3 of the surveyed ArUco markers.*needs four"):
        aruco_markers(found, ARUCO_TABLE)
    blank = tmp_path / "blank.png"
    cv2.imwrite(str(blank), np.full((480, 640), 180, np.uint8))
    out = tmp_path / "c.json"
    assert (
        main(["calibrate", "--image", str(blank), "--checkerboard", "9x6", "--out", str(out)]) == 1
    )
    assert "no checkerboard of 9×6 inner corners" in capsys.readouterr().err
    assert not out.exists()
    assert main(["calibrate", "--image", str(blank), "--out", str(out)]) == 2
    assert "--checkerboard COLSxROWS or --aruco" in capsys.readouterr().err
    assert main(["calibrate", "--image", str(tmp_path / "none.png"), "--checkerboard", "9x6", "--out", str(out)]) == 1  # fmt: skip
    assert "cannot read image" in capsys.readouterr().err
    assert main(["calibrate", "--image", str(blank), "--checkerboard", "nine", "--out", str(out)]) == 1  # fmt: skip
    assert "COLSxROWS" in capsys.readouterr().err

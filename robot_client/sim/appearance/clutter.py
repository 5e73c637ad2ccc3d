"""Objects and cables painted into the table texture, at its edges and against the garment.

Real cells have boxes, power strips, paper and cables at the table's edges (the aRTF
photographs show them in most frames): straight edges and corners that are not seams,
which a seam detector trained on clean tables fires on. In the aRTF photographs a black
power strip and its cables also touch the shirt, with a tangle of light cables and a
plug at one end. Every function paints in place into a ``TableTexture``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from robot_client.sim.appearance.ranges import (
    AgainstGarmentRanges,
    ClutterRanges,
    Count,
    TangleRanges,
    draw_count,
)

CLUTTER_RGB = np.array(  # what lies around a garment in the photographs of real cells
    [
        [0.05, 0.05, 0.06],  # black boxes, power strips, monitor feet
        [0.15, 0.15, 0.16],
        [0.93, 0.93, 0.92],  # paper, white boxes
        [0.62, 0.48, 0.32],  # cardboard
        [0.45, 0.46, 0.48],  # grey plastic, metal
        [0.20, 0.30, 0.55],  # a coloured object
    ]
)
CABLE_STEP_M = 0.02  # a dark cable's random walk
TANGLE_STEP_M = 0.012  # a light cable's, in a tangle

Xy = tuple[float, float]


@dataclass
class TableTexture:
    """A float32 texture (Ty, Tx, 3) of the table top: texel (0, 0) at ``origin`` (m)."""

    tex: np.ndarray
    origin: tuple[float, float]
    texel_m: float

    def to_px(self, xy: np.ndarray) -> np.ndarray:
        """Texel coordinates (..., 2) of table points ``xy`` (..., 2, metres)."""
        return ((np.asarray(xy) - self.origin) / self.texel_m).astype(np.float32)


def add_clutter(
    table: TableTexture, rng: np.random.Generator, centre_xy: Xy, ranges: ClutterRanges
) -> None:
    """Paint objects and cables at the table's edges, away from the garment at ``centre_xy``.

    Each object is a rotated rectangle with a darker rim and a soft shadow on one side;
    each cable a smooth dark curve. Nothing is painted within ``ranges.keep_out_m`` of
    ``centre_xy``, where the garment lies.
    """
    if rng.random() < ranges.clear_p:
        return
    tex, to_px = table.tex, table.to_px
    ty, tx = tex.shape[:2]
    keep_out = ranges.keep_out_m

    def away_point() -> np.ndarray:
        r = rng.uniform(*ranges.distance_m)
        a = rng.uniform(0, 2 * np.pi)
        return np.asarray(centre_xy) + r * np.array([np.cos(a), np.sin(a)])

    for _ in range(draw_count(rng, ranges.objects)):
        centre = away_point()
        w, h = rng.uniform(*ranges.length_m), rng.uniform(*ranges.width_m)
        angle = (
            rng.uniform(0, 180)
            if rng.random() < ranges.any_angle_p
            else rng.normal(0, ranges.axis_angle_sd_deg)
        )
        rect = cv2.boxPoints(((0.0, 0.0), (w, h), angle)) + centre
        # Keep the object out of the garment's disc: push it outwards until no edge is inside.
        direction = (centre - centre_xy) / (np.linalg.norm(centre - centre_xy) + 1e-9)
        for _ in range(20):
            near = distance_to_polygon(np.asarray(centre_xy, float), rect)
            if near >= keep_out:
                break
            rect = rect + direction * (keep_out - near + 0.01)
        poly = np.round(to_px(rect)).astype(np.int32)
        colour = np.clip(
            CLUTTER_RGB[rng.integers(len(CLUTTER_RGB))] + rng.normal(0, ranges.colour_sd, 3), 0, 1
        )
        shadow: np.ndarray = np.zeros((ty, tx), np.float32)
        offset = rng.normal(0, ranges.shadow_offset_sd_m, 2) / table.texel_m
        cv2.fillPoly(shadow, [np.round(poly + offset).astype(np.int32)], 1.0)
        shadow = cv2.GaussianBlur(shadow, (0, 0), 4)
        tex *= (1 - 0.35 * shadow)[..., None]
        cv2.fillPoly(tex, [poly], colour.tolist())
        rim = tuple(float(c) for c in colour * rng.uniform(*ranges.rim_darkening))
        cv2.polylines(tex, [poly], True, rim, thickness=draw_count(rng, ranges.rim_px))
    for _ in range(int(rng.poisson(ranges.cables_mean))):
        start = away_point()
        heading = rng.uniform(0, 2 * np.pi)
        pts = [start]
        for _ in range(ranges.cable_steps):
            heading += rng.normal(0, ranges.cable_turn_sd_rad)
            nxt = pts[-1] + CABLE_STEP_M * np.array([np.cos(heading), np.sin(heading)])
            if np.linalg.norm(nxt - centre_xy) < keep_out:
                break
            pts.append(nxt)
        if len(pts) > 2:
            grey = float(rng.uniform(*ranges.cable_grey))
            paint_cable(tex, to_px(np.array(pts)), grey, draw_count(rng, ranges.cable_px))


def add_objects_against_garment(
    table: TableTexture,
    rng: np.random.Generator,
    centre_xy: Xy,
    ranges: AgainstGarmentRanges,
    cable_px: Count,
    tangle: TangleRanges,
) -> None:
    """Paint, on some tables, a dark object and its cable where the garment lies.

    The camera sees dark fabric-like stripes running into the garment's outline. The
    garment is drawn over the table, so what lies under it is hidden and the rest meets
    its edge. Some of the objects have a tangle of light cables and a plug at the other
    end (``paint_cable_tangle``). The cables are ``cable_px`` texels wide.
    """
    if rng.random() >= ranges.p:
        return
    tex, to_px = table.tex, table.to_px
    for _ in range(draw_count(rng, ranges.objects)):
        r = rng.uniform(*ranges.distance_m)
        a = rng.uniform(0, 2 * np.pi)
        centre = np.asarray(centre_xy) + r * np.array([np.cos(a), np.sin(a)])
        w, h = rng.uniform(*ranges.length_m), rng.uniform(*ranges.width_m)
        angle = rng.uniform(0, 180)
        rect = cv2.boxPoints(((0.0, 0.0), (w, h), angle)) + centre
        poly = np.round(to_px(rect)).astype(np.int32)
        colour = np.clip(
            CLUTTER_RGB[int(rng.integers(2))] + rng.normal(0, ranges.colour_sd, 3), 0, 1
        )
        cv2.fillPoly(tex, [poly], colour.tolist())
        rim = tuple(float(c) for c in colour * rng.uniform(*ranges.rim_brightening))
        cv2.polylines(tex, [poly], True, rim, thickness=draw_count(rng, ranges.rim_px))
        # Its cable: from one end of the object, a smooth curve across the table.
        end = centre + 0.5 * w * np.array([np.cos(np.radians(angle)), np.sin(np.radians(angle))])
        heading = np.radians(angle) + rng.normal(0, ranges.cable_heading_sd_rad)
        pts = [end]
        for _ in range(draw_count(rng, ranges.cable_steps)):
            heading += rng.normal(0, ranges.cable_turn_sd_rad)
            pts.append(pts[-1] + CABLE_STEP_M * np.array([np.cos(heading), np.sin(heading)]))
        grey = float(rng.uniform(*ranges.cable_grey))
        paint_cable(tex, to_px(np.array(pts)), grey, draw_count(rng, cable_px))
        if rng.random() < ranges.tangle_p:
            other_end = 2 * centre - end
            paint_cable_tangle(table, rng, other_end, np.radians(angle) + np.pi, tangle)


def paint_cable_tangle(
    table: TableTexture,
    rng: np.random.Generator,
    anchor: np.ndarray,
    heading: float,
    ranges: TangleRanges,
) -> None:
    """A bundle of light cables from ``anchor`` (m) and a white plug among them.

    Each cable is a curly random walk (``TANGLE_STEP_M`` steps, now and then a loop),
    white to mid grey, drawn a texel or two wide with a darker rim so it reads as a thin
    cylinder: what a detector trained on clean tables takes for a seam or for cloth.
    """
    tex, to_px = table.tex, table.to_px
    ends = []
    for _ in range(draw_count(rng, ranges.cables)):
        h = heading + rng.normal(0, ranges.heading_sd_rad)
        pts = [np.asarray(anchor, float) + rng.normal(0, ranges.start_sd_m, 2)]
        loop = 0
        for _ in range(draw_count(rng, ranges.steps)):
            if loop == 0 and rng.random() < ranges.loop_p:
                loop = draw_count(rng, ranges.loop_steps) * (
                    1 if rng.random() < ranges.loop_left_p else -1
                )
            if loop:
                h += np.sign(loop) * 2 * np.pi / 9
                loop -= int(np.sign(loop))
            else:
                h += rng.normal(0, ranges.turn_sd_rad)
            pts.append(pts[-1] + TANGLE_STEP_M * np.array([np.cos(h), np.sin(h)]))
        ends.append(pts[-1])
        px = np.round(to_px(np.array(pts))).astype(np.int32)
        grey = float(rng.uniform(*ranges.grey))
        width = draw_count(rng, ranges.px)
        rim = grey * float(rng.uniform(*ranges.rim_darkening))
        cv2.polylines(tex, [px], False, (rim, rim, rim), thickness=width + 1, lineType=cv2.LINE_AA)
        cv2.polylines(tex, [px], False, (grey, grey, grey), thickness=width, lineType=cv2.LINE_AA)
    plug = ends[int(rng.integers(len(ends)))]
    size = (rng.uniform(*ranges.plug_length_m), rng.uniform(*ranges.plug_width_m))
    rect = cv2.boxPoints(((0.0, 0.0), size, rng.uniform(0, 180)))
    white = float(rng.uniform(*ranges.plug_white))
    cv2.fillPoly(tex, [np.round(to_px(rect + plug)).astype(np.int32)], (white, white, white))


def paint_cable(tex: np.ndarray, pts_px: np.ndarray, grey: float, width_px: int) -> None:
    """A cable through the texel points ``pts_px``: a grey anti-aliased line ``width_px`` wide."""
    cv2.polylines(
        tex,
        [np.round(pts_px).astype(np.int32)],
        False,
        (grey, grey, grey),
        thickness=width_px,
        lineType=cv2.LINE_AA,
    )


def distance_to_polygon(point: np.ndarray, polygon: np.ndarray) -> float:
    """Distance from ``point`` to the closed ``polygon`` (K, 2); 0 inside it."""
    if (
        cv2.pointPolygonTest(polygon.astype(np.float32), (float(point[0]), float(point[1])), False)
        >= 0
    ):
        return 0.0
    a, b = polygon, np.roll(polygon, -1, axis=0)
    ab = b - a
    t = np.clip(np.sum((point - a) * ab, axis=1) / np.maximum(np.sum(ab * ab, axis=1), 1e-12), 0, 1)
    return float(np.min(np.linalg.norm(a + t[:, None] * ab - point, axis=1)))

"""Pictures for a person: a render with its ground-truth labels drawn over it.

Seam segments are drawn in their type's colour (the colours of the paper's seam-maps:
solid yellow, dotted green, inward cyan, neckline red) with their endpoints marked;
crossings as boxes (shoulder magenta, bottom hem orange, neck point blue). The mask's
outline is traced in white so that one can check that every label lies on the garment.
``show_picture`` puts the clean render beside it, to see the stitch lines under the labels,
with a legend of the seam types and crossings below; ``framing_camera`` frames the whole
garment wherever the physics left it.
"""

from __future__ import annotations

import cv2
import numpy as np
from PIL import Image, ImageDraw, ImageFont

from robot_client.sim.camera import Camera, overhead_camera
from robot_client.sim.labels import SceneLabels

SEAM_COLOURS = {
    "solid": (255, 225, 40),
    "dotted": (40, 220, 60),
    "inward": (40, 220, 230),
    "neckline": (235, 40, 40),
}
CROSSING_COLOURS = {
    "shoulder": (230, 60, 230),
    "bottom_hem": (255, 140, 30),
    "neck_point": (40, 110, 255),
}


def draw_labels(image: np.ndarray, labels: SceneLabels) -> Image.Image:
    """The image (H, W, 3) uint8 with ``labels`` drawn over it, as a PIL image."""
    out = Image.fromarray(image.copy())
    draw = ImageDraw.Draw(out)
    width = max(1, image.shape[0] // 320)
    contours, _ = cv2.findContours(
        labels.mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE
    )
    for contour in contours:
        pts = [tuple(map(int, p)) for p in contour[:, 0]]
        if len(pts) > 1:
            draw.line([*pts, pts[0]], fill=(255, 255, 255), width=1)
    for s in labels.segments:
        colour = SEAM_COLOURS[s.type]
        draw.line([(s.x1, s.y1), (s.x2, s.y2)], fill=colour, width=width)
        for x, y in ((s.x1, s.y1), (s.x2, s.y2)):
            draw.ellipse([x - width, y - width, x + width, y + width], outline=colour)
    for c in labels.crossings:
        draw.rectangle(
            [c.x - c.w / 2, c.y - c.h / 2, c.x + c.w / 2, c.y + c.h / 2],
            outline=CROSSING_COLOURS[c.type],
            width=width,
        )
    return out


def side_by_side(images: list[np.ndarray], height: int) -> np.ndarray:
    """Images scaled to one ``height`` and placed in a row with a thin white gap."""
    row = []
    for img in images:
        w = round(img.shape[1] * height / img.shape[0])
        row.append(cv2.resize(img, (w, height), interpolation=cv2.INTER_AREA))
        row.append(np.full((height, 4, 3), 255, np.uint8))
    return np.concatenate(row[:-1], axis=1)


def framing_camera(positions: np.ndarray, margin: float = 1.3) -> Camera:
    """A near-overhead camera that has the whole garment (its particles' ``positions``,
    (N, 3) in metres) in view with ``margin`` around it, wherever it lies on the table."""
    xy = np.asarray(positions, float)[:, :2]
    low, high = xy.min(axis=0), xy.max(axis=0)
    centre = (low + high) / 2
    extent = float(max(high - low)) * margin
    return overhead_camera(
        target_xy=(float(centre[0]), float(centre[1])),
        height_m=1.3,
        tilt_deg=8.0,
        view_width_m=max(0.6, extent),
    )


def _font(size: int) -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # a Pillow without sized default fonts
        return ImageFont.load_default()


def legend(width: int, scale: float = 1.0) -> Image.Image:
    """A strip naming each seam type (a line of its colour) and crossing type (a box)."""
    size = max(12, round(14 * scale))
    font = _font(size)
    row_h = size * 2
    items = [("line", name, colour) for name, colour in SEAM_COLOURS.items()]
    items += [("box", name.replace("_", " "), colour) for name, colour in CROSSING_COLOURS.items()]
    items.append(("outline", "garment mask outline", (255, 255, 255)))
    strip = Image.new("RGB", (width, row_h * 3), (40, 40, 40))
    draw = ImageDraw.Draw(strip)
    draw.text((8, 4), "seams", fill=(200, 200, 200), font=font)
    draw.text((8, 4 + row_h), "crossings", fill=(200, 200, 200), font=font)
    x = {0: 8 + size * 6, 1: 8 + size * 6, 2: 8}
    for kind, name, colour in items:
        row = 0 if kind == "line" else 1 if kind == "box" else 2
        x0, y0 = x[row], row * row_h + row_h // 2
        if kind == "line":
            draw.line([(x0, y0), (x0 + size * 2, y0)], fill=colour, width=max(2, size // 5))
        elif kind == "box":
            draw.rectangle([x0, y0 - size // 2, x0 + size, y0 + size // 2], outline=colour, width=2)
        else:
            draw.line([(x0, y0), (x0 + size * 2, y0)], fill=colour, width=1)
        label_x = x0 + (size * 2 if kind != "box" else size) + 6
        draw.text((label_x, y0 - size // 2 - 1), name, fill=(235, 235, 235), font=font)
        x[row] = label_x + round(draw.textlength(name, font=font)) + size
    return strip


def show_picture(image: np.ndarray, labels: SceneLabels) -> Image.Image:
    """The clean render and the same render with its labels, side by side, and the legend."""
    drawn = np.asarray(draw_labels(image, labels))
    row = side_by_side([image, drawn], image.shape[0])
    key = np.asarray(legend(row.shape[1], scale=image.shape[0] / 640))
    return Image.fromarray(np.concatenate([row, key], axis=0))

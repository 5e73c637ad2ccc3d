"""Domain randomisation of the simulated cell's look: fabric, prints, stitch lines, table, light, lens.

``sample_appearance(mesh, rng, centre_xy)`` draws everything that decides how a scene
looks, under one seed: the garment's colour and print (plain, stripes, a chest logo,
text-like blocks, an all-over pattern, a two-tone body), a knit texture, the stitch lines
of every seam, the table (white, light wood, grey laminate; sometimes small enough that
the floor shows around it; boxes, paper and cables at its edges), the light (direction,
softness, fall-off, colour), the arms' shadows at the sides, and the camera's blur, noise
and JPEG artefacts. The renderer (``render.py``) calls the colour functions here per pixel.

Fabric is textured in uv space, one texture per panel and side (front and back panels
overlap in uv, so they cannot share one). Seams are drawn into those textures as stitch
lines of their type (paper, Fig. 3): solid as a continuous thin dark/light line pair,
dotted as rows of dashes, inward as a folded-in ridge (shadow line, highlight, soft
band), neckline as a rib band. The camera therefore sees a seam exactly where the fabric
carrying it is visible, which is what the depth-tested labels (``labels.py``) mark.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np

from robot_client.sim.mesh import GarmentMesh, Seam

TEXEL_M = 0.001  # fabric texture resolution: 1 mm resolves stitches at 1280² renders
TABLE_TEXEL_M = 0.003
PRINT_KINDS = ("plain", "stripes", "logo", "text", "allover", "two_tone")
PRINT_WEIGHTS = (0.3, 0.15, 0.15, 0.15, 0.15, 0.1)
TABLE_KINDS = ("white", "wood", "grey")
FLOOR_DEPTH_M = 0.75  # the floor below the table top, seen where the table ends

# Shirt colours seen in the real photographs (sRGB in [0, 1]): dark greys, navy, black,
# white and light grey, blues, teal, green, maroon, purple, olive; drawn with jitter.
GARMENT_PALETTE = np.array(
    [
        [0.22, 0.22, 0.25],
        [0.12, 0.12, 0.14],
        [0.16, 0.18, 0.30],
        [0.90, 0.90, 0.88],
        [0.75, 0.75, 0.74],
        [0.10, 0.45, 0.75],
        [0.35, 0.65, 0.85],
        [0.10, 0.30, 0.30],
        [0.15, 0.55, 0.30],
        [0.45, 0.10, 0.12],
        [0.28, 0.20, 0.38],
        [0.35, 0.38, 0.22],
        [0.85, 0.30, 0.20],
        [0.95, 0.80, 0.30],
    ]
)
TABLE_BASES = {
    "white": ((0.82, 0.82, 0.81), 0.05),
    "wood": ((0.80, 0.75, 0.66), 0.05),
    "grey": ((0.64, 0.64, 0.62), 0.07),
}


@dataclass
class Light:
    direction: np.ndarray  # (3,) unit vector towards the light
    ambient: float  # share of light that arrives from everywhere (soft boxes, walls)
    intensity: float
    colour: np.ndarray  # (3,) white balance of the light
    falloff_centre: np.ndarray  # (2,) table point under the lamp
    falloff: float  # brightness lost per m² away from falloff_centre
    shadow_strength: float  # how dark the garment's cast shadow is
    shadow_softness_m: float  # blur of the cast shadow on the table


@dataclass
class Table:
    kind: str
    extent: tuple[float, float, float, float]  # x0, y0, x1, y1 of the table top, metres
    texture: np.ndarray  # (Ty, Tx, 3) float32 over the extent, TABLE_TEXEL_M per texel
    floor_rgb: np.ndarray  # (3,)


@dataclass
class ArmShadow:
    """A soft elliptical shadow of a robot arm on the scene, in table coordinates."""

    centre: tuple[float, float]
    radii: tuple[float, float]
    strength: float


@dataclass
class Lens:
    blur_px: float  # Gaussian sigma at 640², scaled with the image size
    noise: float  # sensor noise sigma (fraction of full scale)
    jpeg_quality: int | None  # None: no compression artefacts
    exposure: float
    gamma: float


@dataclass
class Appearance:
    """One sampled look of a scene; see the module docstring."""

    print_kind: str
    garment_rgb: np.ndarray
    outside: np.ndarray  # (P, T, T, 3) uint8 fabric textures seen from the outside, per panel
    inside: np.ndarray  # (P, T, T, 3) uint8 the same fabric seen from the inside
    tex_origin: np.ndarray  # (2,) uv (metres) of texel (0, 0)
    light: Light
    table: Table
    lens: Lens
    wrinkles: np.ndarray  # (T, T, 2) float32 slope of fine wrinkles, in uv texels
    arm_shadows: list[ArmShadow] = field(default_factory=list)
    noise_seed: int = 0

    # --- per-pixel colours used by the renderer ---------------------------------------
    def _texels(self, uv: np.ndarray) -> np.ndarray:
        t = self.outside.shape[1]
        return np.clip((uv - self.tex_origin) / TEXEL_M, 0, t - 1.001)

    def fabric_albedo(self, panel: np.ndarray, outside: np.ndarray, uv: np.ndarray) -> np.ndarray:
        """Fabric colour (N, 3) in [0, 1] at uv points (N, 2) of panels (N,), bilinear."""
        panel = np.clip(panel, 0, self.outside.shape[0] - 1)
        st = self._texels(uv)
        result = np.zeros((len(uv), 3), np.float32)
        for tex, sel in ((self.outside, outside), (self.inside, ~outside)):
            if sel.any():
                result[sel] = _bilinear(tex, panel[sel], st[sel]) / 255.0
        return result

    def wrinkle_slope(self, uv: np.ndarray) -> np.ndarray:
        """Slope (N, 2) of the fabric's fine wrinkles at uv points, to tilt the normals."""
        return _bilinear(self.wrinkles[None], np.zeros(len(uv), np.int64), self._texels(uv))

    def table_albedo(self, xy: np.ndarray, on_table: np.ndarray) -> np.ndarray:
        """Colour (H, W, 3) of the table top at table points (H, W, 2), the floor off it."""
        x0, y0, _, _ = self.table.extent
        maps = ((xy - (x0, y0)) / TABLE_TEXEL_M).astype(np.float32)
        out = cv2.remap(
            self.table.texture,
            maps[..., 0],
            maps[..., 1],
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )
        out[~on_table] = self.table.floor_rgb
        return out

    def irradiance(self, normals: np.ndarray | None, xy: np.ndarray) -> np.ndarray:
        """Light (N, 3) reaching surfaces with unit ``normals`` (None: the table's, up) at ``xy``.

        Soft light is a wrapped Lambert term (the lamp is large) plus ambient, dimmed with
        the squared distance from the point under the lamp.
        """
        lt = self.light
        wrap = 0.35
        cos = lt.direction[2] if normals is None else normals @ lt.direction
        lambert = np.clip((cos + wrap) / (1 + wrap), 0, 1)
        d2 = np.sum((xy - lt.falloff_centre) ** 2, axis=1)
        fall = np.clip(1.0 - lt.falloff * d2, 0.55, 1.0)
        level = lt.intensity * (lt.ambient + (1 - lt.ambient) * lambert) * fall
        return (level[:, None] * lt.colour[None, :]).astype(np.float32)

    def arm_shadow_factor(self, xy: np.ndarray) -> np.ndarray:
        """Multiplicative darkening (N,) of the arms' soft shadows at table points."""
        factor = np.ones(len(xy), np.float32)
        for arm in self.arm_shadows:
            d = ((xy - arm.centre) / arm.radii) ** 2
            factor *= 1.0 - arm.strength * np.exp(-np.sum(d, axis=1))
        return factor

    def finish(self, linear: np.ndarray) -> np.ndarray:
        """From scene colours (H, W, 3) in [0, 1] to a camera image (H, W, 3) uint8."""
        rng = np.random.default_rng(self.noise_seed)
        imgsz = linear.shape[0]
        img = np.clip(linear * self.lens.exposure, 0, 1) ** self.lens.gamma
        sigma = self.lens.blur_px * imgsz / 640
        if sigma > 0.05:
            img = cv2.GaussianBlur(img, (0, 0), sigma)
        img = img + rng.normal(0, self.lens.noise, img.shape).astype(np.float32)
        out = np.clip(img * 255 + 0.5, 0, 255).astype(np.uint8)
        if self.lens.jpeg_quality is not None:
            ok, buf = cv2.imencode(
                ".jpg", out[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, self.lens.jpeg_quality]
            )
            if not ok:
                raise RuntimeError("JPEG encoding of the render failed")
            out = cv2.imdecode(buf, cv2.IMREAD_COLOR)[..., ::-1].copy()
        return out


def _bilinear(tex: np.ndarray, layer: np.ndarray, st: np.ndarray) -> np.ndarray:
    """Bilinear samples (N, C) of layered textures ``tex`` (L, T, T, C) at texels ``st`` (N, 2)."""
    i0 = st.astype(np.int64)
    f = (st - i0).astype(np.float32)
    x0, y0, fx, fy = i0[:, 0], i0[:, 1], f[:, 0:1], f[:, 1:2]
    top = tex[layer, y0, x0].astype(np.float32) * (1 - fx) + tex[layer, y0, x0 + 1] * fx
    bottom = tex[layer, y0 + 1, x0].astype(np.float32) * (1 - fx) + tex[layer, y0 + 1, x0 + 1] * fx
    return top * (1 - fy) + bottom * fy


def _wrinkles(rng: np.random.Generator, size: int) -> np.ndarray:
    """Slopes of fine wrinkles: the gradient of a smooth, stretched random height field.

    The physics mesh (2–4 cm edges) cannot fold finer than its edges; real jersey shows
    creases of a few millimetres to centimetres, which this adds to the shading only.
    """
    height = _smooth_noise(rng, (size, size), rng.uniform(4, 8), rng.uniform(10, 25))
    height += 0.5 * _smooth_noise(rng, (size, size), rng.uniform(10, 20))
    gy, gx = np.gradient(height)
    slope = np.stack([gx, gy], axis=-1)
    return (slope * (rng.uniform(0.12, 0.3) / (slope.std() + 1e-9))).astype(np.float32)


# --- sampling ---------------------------------------------------------------------------
def sample_appearance(
    mesh: GarmentMesh, rng: np.random.Generator, centre_xy: tuple[float, float]
) -> Appearance:
    """Draw a look for ``mesh`` lying around ``centre_xy`` on the table (see module docstring)."""
    garment_rgb = _jitter_colour(GARMENT_PALETTE[rng.integers(len(GARMENT_PALETTE))], rng, 0.05)
    print_kind = str(rng.choice(PRINT_KINDS, p=PRINT_WEIGHTS))
    outside, inside, origin = _fabric_textures(mesh, garment_rgb, print_kind, rng)
    wrinkles = _wrinkles(rng, outside.shape[1])
    light = _sample_light(rng, centre_xy)
    table = _sample_table(rng, centre_xy)
    arms = []
    if rng.random() < 0.6:  # the arms hang over both sides of the table in the real cell
        for side in (-1, 1):
            arms.append(
                ArmShadow(
                    centre=(
                        centre_xy[0] + side * rng.uniform(0.55, 0.8),
                        centre_xy[1] + rng.uniform(-0.2, 0.3),
                    ),
                    radii=(rng.uniform(0.08, 0.18), rng.uniform(0.15, 0.35)),
                    strength=float(rng.uniform(0.25, 0.6)),
                )
            )
    lens = Lens(
        blur_px=float(rng.uniform(0.4, 1.4)),
        noise=float(rng.uniform(0.004, 0.02)),
        jpeg_quality=int(rng.integers(40, 95)) if rng.random() < 0.7 else None,
        exposure=float(rng.uniform(0.85, 1.05)),
        gamma=float(rng.uniform(0.9, 1.1)),
    )
    return Appearance(
        print_kind=print_kind,
        garment_rgb=garment_rgb,
        outside=outside,
        inside=inside,
        tex_origin=origin,
        wrinkles=wrinkles,
        light=light,
        table=table,
        lens=lens,
        arm_shadows=arms,
        noise_seed=int(rng.integers(2**31)),
    )


def _jitter_colour(rgb: np.ndarray, rng: np.random.Generator, amount: float) -> np.ndarray:
    return np.clip(
        rgb * rng.uniform(1 - 2 * amount, 1 + 2 * amount) + rng.normal(0, amount, 3), 0.03, 0.97
    )


def _sample_light(rng: np.random.Generator, centre_xy: tuple[float, float]) -> Light:
    tilt = np.radians(rng.uniform(0, 35))
    az = rng.uniform(0, 2 * np.pi)
    direction = np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)])
    warmth = rng.uniform(-0.05, 0.05)
    return Light(
        direction=direction,
        ambient=float(rng.uniform(0.35, 0.65)),
        intensity=float(rng.uniform(0.95, 1.2)),
        colour=np.array([1 + warmth, 1.0, 1 - warmth]),
        falloff_centre=np.asarray(centre_xy) + rng.normal(0, 0.3, 2),
        falloff=float(rng.uniform(0.0, 0.35)),
        shadow_strength=float(rng.uniform(0.15, 0.45)),
        shadow_softness_m=float(rng.uniform(0.004, 0.02)),
    )


def _sample_table(rng: np.random.Generator, centre_xy: tuple[float, float]) -> Table:
    kind = str(rng.choice(TABLE_KINDS, p=(0.45, 0.2, 0.35)))
    base, spread = TABLE_BASES[kind]
    # Table tops vary in brightness much more than in hue.
    rgb = np.clip(np.asarray(base) + rng.normal(0, spread) + rng.normal(0, 0.012, 3), 0, 1)
    # Most photographs show the table filling the frame; some show its edge and the floor.
    margin = (0.4, 0.85) if rng.random() < 0.5 else (1.2, 1.8)
    x0 = centre_xy[0] - rng.uniform(*margin)
    x1 = centre_xy[0] + rng.uniform(*margin)
    y0 = centre_xy[1] - rng.uniform(*margin)
    y1 = centre_xy[1] + rng.uniform(*margin)
    tx = round((x1 - x0) / TABLE_TEXEL_M) + 1
    ty = round((y1 - y0) / TABLE_TEXEL_M) + 1
    tex = np.empty((ty, tx, 3), np.float32)
    tex[:] = rgb
    shade = rng.normal(0, 0.01, (ty, tx)).astype(np.float32)
    shade += 0.02 * _smooth_noise(rng, (ty, tx), 25)
    if kind == "wood":
        # Grain: noise stretched along x, with a few darker growth lines.
        grain = _smooth_noise(rng, (ty, tx), 1.5, 40)
        shade += 0.012 * grain + 0.01 * np.sin(grain * 3.0)
    tex *= 1 + shade[..., None]
    _add_clutter(tex, np.random.default_rng(rng.integers(2**63)), (x0, y0), centre_xy)
    _add_objects_against_garment(
        tex, np.random.default_rng(rng.integers(2**63)), (x0, y0), centre_xy
    )
    floor = np.clip(
        np.asarray([0.30, 0.29, 0.28]) * rng.uniform(0.4, 1.4) + rng.normal(0, 0.015, 3), 0, 1
    )
    return Table(kind=kind, extent=(x0, y0, x1, y1), texture=np.clip(tex, 0, 1), floor_rgb=floor)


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


def _add_clutter(
    tex: np.ndarray,
    rng: np.random.Generator,
    origin: tuple[float, float],
    centre_xy: tuple[float, float],
) -> None:
    """Paint objects and cables into the table texture ``tex`` in place, away from the garment.

    Real cells have boxes, power strips, paper and cables at the table's edges (the aRTF
    photographs show them in most frames): straight edges and corners that are not seams,
    which a seam detector trained on clean tables fires on. Each object is a rotated
    rectangle with a darker rim and a soft shadow on one side; each cable a smooth dark
    curve. Nothing is painted within 0.42 m of ``centre_xy``, where the garment lies.
    """
    if rng.random() < 0.25:  # some tables are clear
        return
    ty, tx = tex.shape[:2]

    def to_px(xy: np.ndarray) -> np.ndarray:
        return ((np.asarray(xy) - origin) / TABLE_TEXEL_M).astype(np.float32)

    def away_point() -> np.ndarray:
        r = rng.uniform(0.42, 0.85)
        a = rng.uniform(0, 2 * np.pi)
        return np.asarray(centre_xy) + r * np.array([np.cos(a), np.sin(a)])

    for _ in range(int(rng.integers(2, 9))):
        centre = away_point()
        w, h = rng.uniform(0.03, 0.35), rng.uniform(0.03, 0.25)
        angle = rng.uniform(0, 180) if rng.random() < 0.5 else rng.normal(0, 5)
        rect = cv2.boxPoints(((0.0, 0.0), (w, h), angle)) + centre
        # Keep the object out of the garment's disc: push it outwards until no edge is inside.
        direction = (centre - centre_xy) / (np.linalg.norm(centre - centre_xy) + 1e-9)
        for _ in range(20):
            near = _distance_to_polygon(np.asarray(centre_xy, float), rect)
            if near >= 0.42:
                break
            rect = rect + direction * (0.42 - near + 0.01)
        poly = np.round(to_px(rect)).astype(np.int32)
        colour = np.clip(CLUTTER_RGB[rng.integers(len(CLUTTER_RGB))] + rng.normal(0, 0.03, 3), 0, 1)
        shadow = np.zeros((ty, tx), np.float32)
        offset = rng.normal(0, 0.012, 2) / TABLE_TEXEL_M
        cv2.fillPoly(shadow, [np.round(poly + offset).astype(np.int32)], 1.0)
        shadow = cv2.GaussianBlur(shadow, (0, 0), 4)
        tex *= (1 - 0.35 * shadow)[..., None]
        cv2.fillPoly(tex, [poly], colour.tolist())
        rim = tuple(float(c) for c in colour * rng.uniform(0.5, 0.8))
        cv2.polylines(tex, [poly], True, rim, thickness=int(rng.integers(1, 4)))
    for _ in range(int(rng.poisson(1.5))):
        start = away_point()
        heading = rng.uniform(0, 2 * np.pi)
        pts = [start]
        for _ in range(40):
            heading += rng.normal(0, 0.25)
            nxt = pts[-1] + 0.02 * np.array([np.cos(heading), np.sin(heading)])
            if np.linalg.norm(nxt - centre_xy) < 0.42:
                break
            pts.append(nxt)
        if len(pts) > 2:
            _paint_cable(tex, to_px(np.array(pts)), float(rng.uniform(0.03, 0.25)), rng)


def _add_objects_against_garment(
    tex: np.ndarray,
    rng: np.random.Generator,
    origin: tuple[float, float],
    centre_xy: tuple[float, float],
) -> None:
    """Paint, on some tables, a dark object and its cable where the garment lies.

    In the aRTF photographs a black power strip and its cables touch the shirt, so the
    camera sees dark fabric-like stripes running into the garment's outline. The garment
    is drawn over the table, so what lies under it is hidden and the rest meets its edge.
    Two tables in five carry one or two such objects, 0.12–0.38 m from ``centre_xy``; half
    of the objects have a tangle of light cables and a plug at one end
    (``_paint_cable_tangle``), as the strip at the top of the aRTF photographs has.
    """
    if rng.random() >= 0.4:
        return

    def to_px(xy: np.ndarray) -> np.ndarray:
        return ((np.asarray(xy) - origin) / TABLE_TEXEL_M).astype(np.float32)

    for _ in range(int(rng.integers(1, 3))):
        r = rng.uniform(0.12, 0.38)
        a = rng.uniform(0, 2 * np.pi)
        centre = np.asarray(centre_xy) + r * np.array([np.cos(a), np.sin(a)])
        w, h = rng.uniform(0.18, 0.45), rng.uniform(0.035, 0.08)
        angle = rng.uniform(0, 180)
        rect = cv2.boxPoints(((0.0, 0.0), (w, h), angle)) + centre
        poly = np.round(to_px(rect)).astype(np.int32)
        colour = np.clip(CLUTTER_RGB[int(rng.integers(2))] + rng.normal(0, 0.02, 3), 0, 1)
        cv2.fillPoly(tex, [poly], colour.tolist())
        rim = tuple(float(c) for c in colour * rng.uniform(1.2, 2.0))
        cv2.polylines(tex, [poly], True, rim, thickness=int(rng.integers(1, 3)))
        # Its cable: from one end of the object, a smooth curve across the table.
        end = centre + 0.5 * w * np.array([np.cos(np.radians(angle)), np.sin(np.radians(angle))])
        heading = np.radians(angle) + rng.normal(0, 0.6)
        pts = [end]
        for _ in range(int(rng.integers(15, 45))):
            heading += rng.normal(0, 0.3)
            pts.append(pts[-1] + 0.02 * np.array([np.cos(heading), np.sin(heading)]))
        _paint_cable(tex, to_px(np.array(pts)), float(rng.uniform(0.03, 0.2)), rng)
        if rng.random() < 0.5:
            other_end = 2 * centre - end
            _paint_cable_tangle(tex, rng, to_px, other_end, np.radians(angle) + np.pi)


def _paint_cable_tangle(
    tex: np.ndarray,
    rng: np.random.Generator,
    to_px: Callable[[np.ndarray], np.ndarray],
    anchor: np.ndarray,
    heading: float,
) -> None:
    """A bundle of 3–7 light cables from ``anchor`` (m) and a white plug among them.

    Each cable is a curly random walk (1.2 cm steps, turns of 0.5 rad, now and then a
    loop), white to mid grey, drawn 1–2 texels wide with a darker rim so it reads as a
    thin cylinder: what a detector trained on clean tables takes for a seam or for cloth.
    """
    ends = []
    for _ in range(int(rng.integers(3, 8))):
        h = heading + rng.normal(0, 0.9)
        pts = [np.asarray(anchor, float) + rng.normal(0, 0.01, 2)]
        loop = 0
        for _ in range(int(rng.integers(12, 45))):
            if loop == 0 and rng.random() < 0.08:
                loop = int(rng.integers(6, 12)) * (1 if rng.random() < 0.5 else -1)
            if loop:
                h += np.sign(loop) * 2 * np.pi / 9
                loop -= int(np.sign(loop))
            else:
                h += rng.normal(0, 0.5)
            pts.append(pts[-1] + 0.012 * np.array([np.cos(h), np.sin(h)]))
        ends.append(pts[-1])
        px = np.round(to_px(np.array(pts))).astype(np.int32)
        grey = float(rng.uniform(0.55, 0.97))
        width = int(rng.integers(1, 3))
        rim = grey * float(rng.uniform(0.55, 0.8))
        cv2.polylines(tex, [px], False, (rim, rim, rim), thickness=width + 1, lineType=cv2.LINE_AA)
        cv2.polylines(tex, [px], False, (grey, grey, grey), thickness=width, lineType=cv2.LINE_AA)
    plug = ends[int(rng.integers(len(ends)))]
    rect = cv2.boxPoints(
        ((0.0, 0.0), (rng.uniform(0.02, 0.04), rng.uniform(0.015, 0.025)), rng.uniform(0, 180))
    )
    white = float(rng.uniform(0.85, 0.98))
    cv2.fillPoly(tex, [np.round(to_px(rect + plug)).astype(np.int32)], (white, white, white))


def _paint_cable(
    tex: np.ndarray, pts_px: np.ndarray, grey: float, rng: np.random.Generator
) -> None:
    """A cable through the texel points ``pts_px``: a grey anti-aliased line 2–4 texels wide."""
    cv2.polylines(
        tex,
        [np.round(pts_px).astype(np.int32)],
        False,
        (grey, grey, grey),
        thickness=int(rng.integers(2, 5)),
        lineType=cv2.LINE_AA,
    )


def _distance_to_polygon(point: np.ndarray, polygon: np.ndarray) -> float:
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


# --- fabric textures --------------------------------------------------------------------
def seam_panels(mesh: GarmentMesh, seam: Seam) -> list[int]:
    """Panels whose fabric carries ``seam``: those with a face on one of its edges."""
    if seam.panel is not None:
        return [int(seam.panel)]
    v = np.asarray(seam.vertices)
    on_seam = np.isin(mesh.faces, v)
    touching = on_seam.sum(axis=1) >= 2
    return sorted({int(p) for p in np.unique(mesh.face_panel[touching])})


def _fabric_textures(
    mesh: GarmentMesh, rgb: np.ndarray, print_kind: str, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    uv = np.asarray(mesh.uv, dtype=float)
    margin = 0.02
    origin = uv.min(axis=0) - margin
    size = int(np.ceil((uv.max(axis=0) - origin + margin).max() / TEXEL_M)) + 1
    n_panels = int(mesh.face_panel.max()) + 1
    knit = _knit(rng, size)
    base = np.empty((size, size, 3), np.float32)
    base[:] = rgb
    base *= 1 + knit[..., None]
    ss = np.arange(size) * TEXEL_M
    u_m, v_m = np.meshgrid(ss + origin[0], ss + origin[1])
    decorated = _decorate(base, print_kind, mesh, rgb, u_m, v_m, origin, rng)
    outside = np.repeat(decorated[None], n_panels, axis=0)
    if print_kind in ("logo", "text"):  # chest prints are on the front panel only
        outside[1:] = base
    inside = (
        outside * 0.82
        if print_kind in ("stripes", "two_tone")
        else np.repeat(base[None] * 0.82, n_panels, axis=0)
    )
    thread = _thread_colour(rgb, rng)
    for seam in mesh.seams:
        pts = (uv[np.asarray(seam.vertices)] - origin) / TEXEL_M
        if len(pts) < 2:
            continue
        strokes = _stitch_strokes(outside.shape[1:3], pts, seam.type, thread, rng)
        for p in seam_panels(mesh, seam):
            for layer in (outside, inside):
                for canvas, colour, strength in strokes:
                    _blend(layer[p], canvas, colour, strength)
    to8 = lambda a: np.clip(a * 255 + 0.5, 0, 255).astype(np.uint8)  # noqa: E731
    return to8(outside), to8(inside), origin


def _smooth_noise(
    rng: np.random.Generator, shape: tuple[int, int], sigma_y: float, sigma_x: float | None = None
) -> np.ndarray:
    """Unit-variance Gaussian noise smoothed over ``sigma`` texels, made at a coarser scale.

    Blurring a large texture with a wide kernel is the slow part of a look; noise drawn
    on a grid ``sigma / 3`` times coarser and resized up is indistinguishable and cheap.
    """
    sigma_x = sigma_y if sigma_x is None else sigma_x
    fy, fx = max(1.0, sigma_y / 3), max(1.0, sigma_x / 3)
    small = (max(2, int(shape[0] / fy) + 2), max(2, int(shape[1] / fx) + 2))
    noise = rng.normal(0, 1, small).astype(np.float32)
    noise = cv2.GaussianBlur(noise, (0, 0), sigmaX=sigma_x / fx, sigmaY=sigma_y / fy)
    noise = cv2.resize(
        noise, (int(small[1] * fx), int(small[0] * fy)), interpolation=cv2.INTER_CUBIC
    )
    noise = noise[: shape[0], : shape[1]]
    return (noise - noise.mean()) / (noise.std() + 1e-6)


def _knit(rng: np.random.Generator, size: int) -> np.ndarray:
    """Relative brightness variation of a jersey knit: fine wales along v, soft blotches."""
    fine = cv2.GaussianBlur(
        rng.normal(0, 1, (size, size)).astype(np.float32), (0, 0), sigmaX=0.5, sigmaY=1.5
    )
    blotch = _smooth_noise(rng, (size, size), 30)
    return 0.05 * fine / (fine.std() + 1e-6) + 0.025 * blotch


def _contrast_colour(rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A palette colour clearly lighter or darker than ``rgb`` (prints, contrasting thread)."""
    brightness = GARMENT_PALETTE.mean(axis=1)
    far = np.flatnonzero(np.abs(brightness - rgb.mean()) > 0.3)
    pick = GARMENT_PALETTE[rng.choice(far)] if len(far) else 1 - rgb
    return _jitter_colour(pick, rng, 0.05)


def _chest(mesh: GarmentMesh) -> tuple[np.ndarray, float]:
    """Chest centre in uv and the body's half-width: between the neck points and the middle."""
    uv = np.asarray(mesh.uv, dtype=float)
    front = np.unique(mesh.faces[mesh.face_panel == 0])
    centre = uv[front].mean(axis=0)
    necks = [c.vertex for c in mesh.crossings if c.type == "neck_point"]
    if necks:
        centre = centre + 0.45 * (uv[necks].mean(axis=0) - centre)
    width = np.ptp(uv[front, 0]) / 4
    return centre, float(width)


def _decorate(
    base: np.ndarray,
    kind: str,
    mesh: GarmentMesh,
    rgb: np.ndarray,
    u_m: np.ndarray,
    v_m: np.ndarray,
    origin: np.ndarray,
    rng: np.random.Generator,
) -> np.ndarray:
    out = base.copy()
    ink = _contrast_colour(rgb, rng)
    if kind == "stripes":
        period = rng.uniform(0.015, 0.08)
        duty = rng.uniform(0.15, 0.5)
        phase = rng.uniform(0, period)
        along = v_m if rng.random() < 0.8 else u_m
        band = ((along + phase) % period) < duty * period
        out[band] = out[band] * 0.3 + ink * 0.7
    elif kind == "two_tone":
        split = np.quantile(v_m[np.isfinite(v_m)], rng.uniform(0.35, 0.65))
        part = v_m > split if rng.random() < 0.5 else v_m < split
        out[part] = out[part] / np.maximum(rgb, 1e-3) * ink
    elif kind == "allover":
        size = base.shape[0]
        noise = cv2.GaussianBlur(
            rng.normal(0, 1, (size, size)).astype(np.float32), (0, 0), rng.uniform(3, 12)
        )
        blobs = noise > np.quantile(noise, rng.uniform(0.6, 0.85))
        out[blobs] = out[blobs] * 0.25 + ink * 0.75
    elif kind in ("logo", "text"):
        centre, half_width = _chest(mesh)
        c = ((centre - origin) / TEXEL_M).astype(int)
        s = int(half_width * rng.uniform(0.4, 1.0) / TEXEL_M)
        canvas = np.zeros(base.shape[:2], np.uint8)
        if kind == "logo":
            if rng.random() < 0.5:
                cv2.circle(canvas, tuple(c), s, 255, -1, cv2.LINE_AA)
            else:
                cv2.rectangle(canvas, tuple(c - s), tuple(c + s), 255, -1, cv2.LINE_AA)
            _text_blocks(canvas, c, s, rng, value=0)
        else:
            _text_blocks(canvas, c, s, rng, value=255)
        alpha = (canvas.astype(np.float32) / 255.0)[..., None] * rng.uniform(0.7, 0.95)
        out = out * (1 - alpha) + ink * alpha
    return out


def _text_blocks(
    canvas: np.ndarray, c: np.ndarray, s: int, rng: np.random.Generator, value: int
) -> None:
    """Rows of letter-sized blocks, like the slogans printed on many shirts."""
    rows = int(rng.integers(2, 6))
    height = max(3, int(2 * s / (rows * 1.6)))
    for r in range(rows):
        y = int(c[1] - s + r * height * 1.6 + 0.3 * height)
        x = int(c[0] - s * rng.uniform(0.7, 1.0))
        end = int(c[0] + s * rng.uniform(0.7, 1.0))
        while x < end:
            w = int(height * rng.uniform(0.35, 0.7))
            if rng.random() < 0.85:
                cv2.rectangle(canvas, (x, y), (x + w, y + height), value, -1)
            x += w + max(1, int(height * 0.2))


def _thread_colour(rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Stitching thread: the fabric's colour, a bit darker or lighter, sometimes contrasting."""
    if rng.random() < 0.15:
        return _contrast_colour(rgb, rng)
    # A thread a little off the fabric's tone; on very dark fabric only a lighter one shows.
    factor = (
        rng.uniform(1.3, 1.8)
        if rgb.mean() < 0.2
        else rng.choice([rng.uniform(0.55, 0.8), rng.uniform(1.2, 1.5)])
    )
    return np.clip(rgb * factor + (0.04 if rgb.mean() < 0.2 else 0.0), 0, 1)


def _offset(pts: np.ndarray, d: float) -> np.ndarray:
    """The polyline ``pts`` (K, 2) moved sideways by ``d`` texels."""
    t = np.gradient(pts, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True) + 1e-9
    return pts + d * np.stack([-t[:, 1], t[:, 0]], axis=1)


def _resample(pts: np.ndarray, step: float) -> np.ndarray:
    """Points every ``step`` texels along the polyline (arc length)."""
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    at = np.arange(0.0, s[-1] + 1e-9, step)
    return np.stack([np.interp(at, s, pts[:, 0]), np.interp(at, s, pts[:, 1])], axis=1)


def _blend(tex: np.ndarray, canvas: np.ndarray, colour: np.ndarray, strength: float) -> None:
    """Paint ``colour`` into ``tex`` where ``canvas`` is drawn, only over its bounding box."""
    x, y, w, h = cv2.boundingRect(canvas)
    if w == 0 or h == 0:
        return
    alpha = (canvas[y : y + h, x : x + w].astype(np.float32) / 255.0)[..., None] * strength
    sub = tex[y : y + h, x : x + w]
    sub *= 1 - alpha
    sub += alpha * colour


def _polyline(canvas: np.ndarray, pts: np.ndarray, width: float) -> None:
    cv2.polylines(
        canvas,
        [np.round(pts * 4).astype(np.int32)],
        False,
        255,
        max(1, round(width)),
        cv2.LINE_AA,
        shift=2,
    )


def _stitch_strokes(
    shape: tuple[int, int], pts: np.ndarray, kind: str, thread: np.ndarray, rng: np.random.Generator
) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """The strokes (canvas, colour, strength) of one seam of ``kind`` along ``pts`` (K, 2, texels).

    Drawn once per seam and painted into each panel and side that carries it. A seam on
    the garment's contour shows only its inner half, as a real overlocked edge does.
    """
    mm = 1.0 / (TEXEL_M * 1000)  # texels per millimetre

    def canvas() -> np.ndarray:
        return np.zeros(shape, np.uint8)

    dark, light = canvas(), canvas()
    if kind == "solid":
        _polyline(dark, pts, 3.0 * mm)
        for side in (-1, 1):
            _polyline(light, _offset(pts, side * 3.5 * mm), 2.0 * mm)
        return [(dark, thread * 0.55, 0.8), (light, np.minimum(thread * 1.5 + 0.12, 1), 0.5)]
    if kind == "dotted":
        # Rows of dashes, as a cover-stitched hem shows them: a dash joins consecutive fine
        # samples whose arc length falls in the "on" part of the stitch period.
        dash, gap = rng.uniform(3.0, 5.0) * mm, rng.uniform(2.0, 3.0) * mm
        step = 0.5
        for off in (-3.0 * mm, 3.0 * mm):
            fine = np.round(_resample(_offset(pts, off), step) * 4).astype(np.int32)
            on = (np.arange(len(fine)) * step) % (dash + gap) < dash
            pieces = [fine[i : i + 2] for i in np.flatnonzero(on[:-1] & on[1:])]
            cv2.polylines(dark, pieces, False, 255, max(1, round(1.6 * mm)), cv2.LINE_AA, shift=2)
        _polyline(light, pts, 5 * mm)
        return [(light, np.clip(thread * 0.9, 0, 1), 0.15), (dark, thread * 0.8, 0.85)]
    if kind == "inward":
        # The allowance folded under makes a ridge: a soft shadow band, a highlight on its
        # lit flank and a dark crease line.
        band = canvas()
        _polyline(band, pts, 12 * mm)
        band = cv2.GaussianBlur(band, (0, 0), 2.5 * mm)
        _polyline(light, _offset(pts, 2.5 * mm), 2.0 * mm)
        _polyline(dark, pts, 2.2 * mm)
        return [
            (band, thread * 0.5, 0.3),
            (light, np.minimum(thread * 1.6 + 0.15, 1), 0.45),
            (dark, thread * 0.35, 0.8),
        ]
    if kind == "neckline":
        width = rng.uniform(12, 20) * mm
        band, ribs = canvas(), canvas()
        _polyline(band, pts, 2 * width)
        along = _resample(pts, 2.5 * mm)
        pairs = np.stack([_offset(along, -width), _offset(along, width)], axis=1)
        cv2.polylines(
            ribs, list(np.round(pairs * 4).astype(np.int32)), False, 255, 1, cv2.LINE_AA, shift=2
        )
        for side in (-1, 1):
            _polyline(dark, _offset(pts, side * width), 1.8 * mm)
        return [(band, thread * 0.8, 0.4), (ribs, thread * 0.6, 0.3), (dark, thread * 0.45, 0.75)]
    raise ValueError(f"unknown seam type {kind!r}")

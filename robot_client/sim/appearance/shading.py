"""Light, the arms' shadows and the lens: how the scene's colours become a camera image.

The light is a large lamp (a wrapped Lambert term plus ambient, dimmed away from the
point under the lamp) of a sampled direction, softness, fall-off and colour; the robot
arms hanging over both sides of the table cast soft elliptical shadows; the lens blurs,
adds sensor noise, applies exposure and a tone curve and, sometimes, JPEG artefacts.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from robot_client.sim.appearance.ranges import (
    ArmShadowRanges,
    LensRanges,
    LightRanges,
    draw_count,
)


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


def sample_light(
    rng: np.random.Generator, centre_xy: tuple[float, float], ranges: LightRanges
) -> Light:
    tilt = np.radians(rng.uniform(*ranges.tilt_deg))
    az = rng.uniform(0, 2 * np.pi)
    direction = np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)])
    warmth = rng.uniform(*ranges.warmth)
    return Light(
        direction=direction,
        ambient=float(rng.uniform(*ranges.ambient)),
        intensity=float(rng.uniform(*ranges.intensity)),
        colour=np.array([1 + warmth, 1.0, 1 - warmth]),
        falloff_centre=np.asarray(centre_xy) + rng.normal(0, ranges.falloff_centre_sd_m, 2),
        falloff=float(rng.uniform(*ranges.falloff_per_m2)),
        shadow_strength=float(rng.uniform(*ranges.shadow_strength)),
        shadow_softness_m=float(rng.uniform(*ranges.shadow_softness_m)),
    )


def sample_arm_shadows(
    rng: np.random.Generator, centre_xy: tuple[float, float], ranges: ArmShadowRanges
) -> list[ArmShadow]:
    """Both arms' shadows, one at each side of the garment, or none."""
    arms: list[ArmShadow] = []
    if rng.random() < ranges.p:
        for side in (-1, 1):
            arms.append(
                ArmShadow(
                    centre=(
                        centre_xy[0] + side * rng.uniform(*ranges.side_offset_m),
                        centre_xy[1] + rng.uniform(*ranges.along_offset_m),
                    ),
                    radii=(
                        rng.uniform(*ranges.radius_across_m),
                        rng.uniform(*ranges.radius_along_m),
                    ),
                    strength=float(rng.uniform(*ranges.strength)),
                )
            )
    return arms


def sample_lens(rng: np.random.Generator, ranges: LensRanges) -> Lens:
    blur_px = float(rng.uniform(*ranges.blur_px))
    noise = float(rng.uniform(*ranges.noise))
    jpeg_quality = draw_count(rng, ranges.jpeg_quality) if rng.random() < ranges.jpeg_p else None
    return Lens(
        blur_px=blur_px,
        noise=noise,
        jpeg_quality=jpeg_quality,
        exposure=float(rng.uniform(*ranges.exposure)),
        gamma=float(rng.uniform(*ranges.gamma)),
    )


def irradiance(light: Light, normals: np.ndarray | None, xy: np.ndarray) -> np.ndarray:
    """Light (N, 3) reaching surfaces with unit ``normals`` (None: the table's, up) at ``xy``.

    Soft light is a wrapped Lambert term (the lamp is large) plus ambient, dimmed with
    the squared distance from the point under the lamp.
    """
    wrap = 0.35
    cos = light.direction[2] if normals is None else normals @ light.direction
    lambert = np.clip((cos + wrap) / (1 + wrap), 0, 1)
    d2 = np.sum((xy - light.falloff_centre) ** 2, axis=1)
    fall = np.clip(1.0 - light.falloff * d2, 0.55, 1.0)
    level = light.intensity * (light.ambient + (1 - light.ambient) * lambert) * fall
    return (level[:, None] * light.colour[None, :]).astype(np.float32)


def arm_shadow_factor(arms: list[ArmShadow], xy: np.ndarray) -> np.ndarray:
    """Multiplicative darkening (N,) of the arms' soft shadows at table points."""
    factor = np.ones(len(xy), np.float32)
    for arm in arms:
        d = ((xy - arm.centre) / arm.radii) ** 2
        factor *= 1.0 - arm.strength * np.exp(-np.sum(d, axis=1))
    return factor


def finish(lens: Lens, noise_seed: int, linear: np.ndarray) -> np.ndarray:
    """From scene colours (H, W, 3) in [0, 1] to a camera image (H, W, 3) uint8."""
    rng = np.random.default_rng(noise_seed)
    imgsz = linear.shape[0]
    img: np.ndarray = np.clip(linear * lens.exposure, 0, 1) ** lens.gamma
    sigma = lens.blur_px * imgsz / 640
    if sigma > 0.05:
        img = cv2.GaussianBlur(img, (0, 0), sigma)
    img = img + rng.normal(0, lens.noise, img.shape).astype(np.float32)
    out: np.ndarray = np.clip(img * 255 + 0.5, 0, 255).astype(np.uint8)
    if lens.jpeg_quality is not None:
        ok, buf = cv2.imencode(
            ".jpg", out[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, lens.jpeg_quality]
        )
        if not ok:
            raise RuntimeError("JPEG encoding of the render failed")
        decoded = cv2.imdecode(buf, cv2.IMREAD_COLOR)
        if decoded is None:
            raise RuntimeError("JPEG decoding of the render failed")
        out = decoded[..., ::-1].copy()
    return out

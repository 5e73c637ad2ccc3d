"""The simulated cell's renderer: the garment on the table as the overhead camera sees it.

Rasterisation runs in OpenGL through moderngl on a headless EGL context (Mesa's
llvmpipe on these CPUs; a GPU's driver where one is present): it writes, per pixel, the
id of the nearest garment triangle and its perspective-correct barycentric coordinates,
with the z-buffer deciding what is nearest. Everything else is deferred shading in
numpy from those two buffers: uv, normals and positions are interpolated, the fabric
texture of the triangle's panel and side is sampled (``appearance``), and the table,
floor, cast shadow, contact darkening, fold occlusion, arm shadows and lens effects are
added. The same buffers give the labels their depth test (``labels.py``).
docs/sim.md records why this backend was chosen (measured against a numpy rasteriser).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from robot_client.sim.appearance import FLOOR_DEPTH_M, Appearance
from robot_client.sim.camera import Camera
from robot_client.sim.mesh import GarmentMesh

_VERTEX_SHADER = """
#version 330
in vec4 in_clip;
in vec2 in_bary;
out vec2 bary;
void main() {
    gl_Position = in_clip;
    bary = in_bary;
}
"""
# Channel 0 holds face id + 1 (0 = no garment), exact in float32 below 2**24 faces.
_FRAGMENT_SHADER = """
#version 330
in vec2 bary;
out vec4 frag;
void main() {
    frag = vec4(float(gl_PrimitiveID + 1), bary.x, bary.y, 1.0);
}
"""
_CORNER_BARY = np.array([[1.0, 0.0], [0.0, 1.0], [0.0, 0.0]], np.float32)


@dataclass
class RenderResult:
    """One rendered view; every array is (imgsz, imgsz[, ...]) in image rows and columns."""

    image: np.ndarray  # (H, W, 3) uint8 RGB
    depth: np.ndarray  # (H, W) float32 metres along the optical axis, garment or table/floor
    mask: np.ndarray  # (H, W) bool, True on the garment
    face_id: np.ndarray  # (H, W) int32 triangle seen at each pixel, -1 off the garment
    outside: np.ndarray  # (H, W) bool, True where the garment shows its outer side
    camera: Camera
    imgsz: int


class _GlRasterizer:
    """One headless OpenGL context per process, with framebuffers cached per image size."""

    def __init__(self) -> None:
        import moderngl

        try:
            # moderngl's stub types every keyword setting as a dict; the backend is a name.
            self.ctx = moderngl.create_standalone_context(backend="egl")  # type: ignore[arg-type]
        except Exception as exc:
            raise RuntimeError(
                "the renderer needs a headless OpenGL 3.3 context through EGL "
                "(Debian: apt-get install libegl1 libgl1-mesa-dri)"
            ) from exc
        self.program = self.ctx.program(
            vertex_shader=_VERTEX_SHADER, fragment_shader=_FRAGMENT_SHADER
        )
        self.framebuffers: dict[int, object] = {}

    def framebuffer(self, imgsz: int):
        if imgsz not in self.framebuffers:
            colour = self.ctx.texture((imgsz, imgsz), 4, dtype="f4")
            depth = self.ctx.depth_renderbuffer((imgsz, imgsz))
            self.framebuffers[imgsz] = self.ctx.framebuffer([colour], depth)
        return self.framebuffers[imgsz]

    def rasterize(self, clip: np.ndarray, imgsz: int) -> tuple[np.ndarray, np.ndarray]:
        """Face ids (H, W) int32 (-1: none) and barycentrics (H, W, 3) of triangles ``clip`` (F, 3, 4)."""
        import moderngl

        n_faces = clip.shape[0]
        data = np.concatenate(
            [clip.reshape(-1, 4).astype(np.float32), np.tile(_CORNER_BARY, (n_faces, 1))], axis=1
        )
        fbo = self.framebuffer(imgsz)
        fbo.use()
        fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        self.ctx.enable(moderngl.DEPTH_TEST)
        self.ctx.disable(moderngl.CULL_FACE)
        vbo = self.ctx.buffer(data.tobytes())
        vao = self.ctx.vertex_array(self.program, [(vbo, "4f 2f", "in_clip", "in_bary")])
        vao.render(moderngl.TRIANGLES)
        raw = np.frombuffer(fbo.read(components=4, dtype="f4"), np.float32)
        vao.release()
        vbo.release()
        buf = raw.reshape(imgsz, imgsz, 4)[::-1]  # OpenGL rows run bottom-up
        face_id = buf[..., 0].astype(np.int32) - 1
        bary = np.empty((imgsz, imgsz, 3), np.float32)
        bary[..., :2] = buf[..., 1:3]
        bary[..., 2] = 1.0 - buf[..., 1] - buf[..., 2]
        return face_id, bary


_RASTERIZER: _GlRasterizer | None = None


def rasterize(
    camera: Camera, positions: np.ndarray, faces: np.ndarray, imgsz: int
) -> tuple[np.ndarray, np.ndarray]:
    """Z-buffered face ids (H, W) (-1: none) and barycentrics (H, W, 3) of a triangle mesh."""
    global _RASTERIZER
    if _RASTERIZER is None:
        _RASTERIZER = _GlRasterizer()
    clip = camera.clip_coordinates(positions, imgsz)[faces]
    return _RASTERIZER.rasterize(clip, imgsz)


def outward_sign(mesh: GarmentMesh) -> np.ndarray:
    """Per face, +1 where the winding's normal points out of the garment, -1 where inwards.

    On the flat rest state the front panel (and pockets) face up and the back panel (1)
    faces the table, which fixes the outer side whatever winding the pattern used.
    """
    p = np.asarray(mesh.rest_positions, dtype=float)
    f = mesh.faces
    nz = np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]])[:, 2]
    up = np.where(nz >= 0, 1.0, -1.0)
    return np.where(mesh.face_panel == 1, -up, up)


def _camera_facing_normals(
    positions: np.ndarray, faces: np.ndarray, eye: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Vertex normals (N, 3) turned towards the camera, and the winding's facing per face (F,)."""
    a, b, c = positions[faces[:, 0]], positions[faces[:, 1]], positions[faces[:, 2]]
    n = np.cross(b - a, c - a)
    facing = np.einsum("ij,ij->i", n, eye - (a + b + c) / 3) > 0
    # Accumulating camera-facing normals keeps a fold edge (front meeting back) smooth
    # instead of cancelling the two layers' opposite windings.
    n = np.where(facing[:, None], n, -n)
    vn = np.zeros_like(positions)
    for k in range(3):
        np.add.at(vn, faces[:, k], n)
    vn /= np.linalg.norm(vn, axis=1, keepdims=True) + 1e-12
    return vn, facing


def _blur(a: np.ndarray, sigma_px: float) -> np.ndarray:
    return cv2.GaussianBlur(a, (0, 0), max(sigma_px, 0.3))


def render_scene(
    mesh: GarmentMesh,
    positions: np.ndarray,
    camera: Camera,
    appearance: Appearance,
    imgsz: int = 640,
) -> RenderResult:
    """Render the garment ``mesh`` at ``positions`` (N, 3) on the table, ``imgsz`` × ``imgsz``."""
    positions = np.asarray(positions, dtype=float)
    if positions.shape != (mesh.n_vertices, 3):
        raise ValueError(
            f"positions have shape {positions.shape}, the mesh needs ({mesh.n_vertices}, 3)"
        )
    if not np.all(np.isfinite(positions)):
        raise ValueError("positions contain NaN or infinity")
    if not 16 <= imgsz <= 4096:
        raise ValueError(f"image size {imgsz} is outside [16, 4096]")
    faces = np.asarray(mesh.faces)
    eye = np.asarray(camera.eye, dtype=float)
    face_id, bary = rasterize(camera, positions, faces, imgsz)
    mask = face_id >= 0
    rays = camera.pixel_rays(imgsz)
    forward = camera.rotation()[2]

    # --- the table and the floor behind it: ray-plane intersections ------------------------
    t_table = -eye[2] / np.minimum(rays[..., 2], -1e-9)
    hit = eye + rays * t_table[..., None]
    x0, y0, x1, y1 = appearance.table.extent
    on_table = (hit[..., 0] >= x0) & (hit[..., 0] <= x1) & (hit[..., 1] >= y0) & (hit[..., 1] <= y1)
    t_floor = (-FLOOR_DEPTH_M - eye[2]) / np.minimum(rays[..., 2], -1e-9)
    t_bg = np.where(on_table, t_table, t_floor)
    bg_point = eye + rays * t_bg[..., None]
    depth = (t_bg * (rays @ forward)).astype(np.float32)

    # --- the garment: deferred attributes from face ids and barycentrics ----------------
    vn, facing = _camera_facing_normals(positions, faces, eye)
    outward = outward_sign(mesh)
    fid = face_id[mask]
    b = bary[mask][..., None]
    corners = faces[fid]
    p_px = np.sum(positions[corners] * b, axis=1)
    uv_px = np.sum(np.asarray(mesh.uv, dtype=float)[corners] * b, axis=1)
    # Fine wrinkles tilt the interpolated normal (shading only; the geometry is the mesh's).
    n_px = np.sum(vn[corners] * b, axis=1)
    n_px[:, :2] += appearance.wrinkle_slope(uv_px) * np.abs(n_px[:, 2:3])
    n_px /= np.linalg.norm(n_px, axis=1, keepdims=True) + 1e-12
    outside_px = facing[fid] == (outward[fid] > 0)
    depth[mask] = (p_px - eye) @ forward
    outside = np.zeros(mask.shape, bool)
    outside[mask] = outside_px

    # --- colours ------------------------------------------------------------------------
    table_rgb = appearance.table_albedo(bg_point[..., :2], on_table)
    light_bg = appearance.irradiance(None, bg_point[..., :2].reshape(-1, 2))
    colour = table_rgb * light_bg.reshape(imgsz, imgsz, 3)

    px_per_m = camera.focal_px(imgsz) / float(np.median(depth))
    # Cast shadow: the garment projected along the light onto the table, softened.
    light = appearance.light
    drop = positions - np.outer(positions[:, 2] / max(light.direction[2], 0.2), light.direction)
    shadow_id, _ = rasterize(camera, drop, faces, imgsz)
    shadow = _blur((shadow_id >= 0).astype(np.float32), light.shadow_softness_m * px_per_m)
    contact = _blur(mask.astype(np.float32), 0.006 * px_per_m)
    darken = 1 - light.shadow_strength * shadow - 0.25 * contact
    colour *= np.where(mask, 1.0, darken)[..., None]

    albedo = appearance.fabric_albedo(mesh.face_panel[fid], outside_px, uv_px)
    # Folds: pixels lower than their surroundings receive less of the soft light.
    height = np.zeros(mask.shape, np.float32)
    height[mask] = p_px[:, 2]
    valley = np.clip((_blur(height, 0.02 * px_per_m) - height) / 0.025, 0, 0.45)
    occlusion = 1 - valley[mask]
    colour[mask] = albedo * appearance.irradiance(n_px, p_px[:, :2]) * occlusion[:, None]

    # The arms' shadows are smooth over tens of centimetres: evaluated on a coarse grid of
    # table points (ignoring the garment's height) and resized.
    step = max(1, imgsz // 80)
    coarse = bg_point[::step, ::step, :2]
    arms = appearance.arm_shadow_factor(coarse.reshape(-1, 2)).reshape(coarse.shape[:2])
    colour *= cv2.resize(arms, (imgsz, imgsz), interpolation=cv2.INTER_LINEAR)[..., None]
    image = appearance.finish(colour)
    return RenderResult(
        image=image,
        depth=depth,
        mask=mask,
        face_id=face_id,
        outside=outside,
        camera=camera,
        imgsz=imgsz,
    )

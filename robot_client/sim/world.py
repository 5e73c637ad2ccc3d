"""The simulated world: a garment on the table, two grippers, and the physics they act by.

``SimWorld`` couples a ``ClothEngine`` with two grippers that grasp the garment vertex
under a table point (or one given vertex) and carry it kinematically. It executes dual-arm
trajectories of ``robot_client.motion`` by stepping the physics at the engine's substep
along them (it implements the ``DualArmExecutor`` protocol of ``robot_client.cell``),
holds, lets the garment settle, and simulates the wrist F/T sensors from the constraint
force at the grasped vertices, and an empty gripper's contact with the fabric or the table
under it (``contact_force``). The primitives themselves (Grasp&Fling and Randomize,
paper Sec. V-A) are those of the real cell, ``robot_client.cell.Cell``, run on the
simulated devices of ``robot_client.sim.cell`` over this world. The world also measures
the true coverage of the current state, the area of the union of the triangles projected
on the table, by sampling pixel centres on a fine grid (an unbiased estimate whose error
shrinks with the cell size), and keeps the flattened reference state: the pattern lying
flat in the middle of the table, neck towards the robot, from which ncov is normalised.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import BaseModel, Field

from robot_client.motion import DualArmTrajectory
from robot_client.params import PrimitiveParams
from robot_client.sim.engine import ClothEngine, PbdEngine, PbdParams
from robot_client.sim.garments import GarmentSpec, _right_half, build_garment
from robot_client.sim.mesh import GarmentMesh

Side = Literal["left", "right"]
SIDES: tuple[Side, Side] = ("left", "right")


class SimWorldConfig(BaseModel):
    """The simulated cell's geometry (table frame of ``robot_client.devices``, metres)."""

    version: int = 1
    table_size_m: tuple[float, float] = (1.4, 1.0)
    grasp_radius_m: float = Field(0.03, gt=0, description="Reach of a grasp around its point")
    grasp_height_tolerance_m: float = Field(
        0.02, ge=0, description="A closing gripper this far above the fabric holds nothing"
    )
    contact_force_n: float = Field(
        5.0,
        gt=0,
        description="What an empty gripper's wrist sensor reads once its tool point is as "
        "low as the fabric under it, or the table (``SimWorld.contact_force``)",
    )
    home_height_m: float = Field(0.30, gt=0, description="Where the grippers wait")
    home_spread_m: float = Field(0.70, gt=0, description="Distance between the waiting grippers")
    fling_start_back_m: float = Field(
        0.0,
        description="The stretch happens this far behind the table centre (towards the robot); "
        "over the centre, the fling's 0.35 m stroke and 0.7 m lay-down end 0.35 m behind it, "
        "0.15 m inside the robot's edge, and lay the garment across the middle of the table",
    )
    cycle_s: float = Field(0.008, gt=0, description="The arms' controller cycle")
    coverage_cell_m: float = Field(0.0025, gt=0, description="Grid cell of the coverage estimate")
    randomize_height_spread_m: float = Field(
        0.06,
        ge=0,
        description="Randomize releases at the lift height ± this (uniform): a hand-held or "
        "repeated drop is never from exactly one height",
    )
    randomize_release_spread_m: float = Field(
        0.04, ge=0, description="Standard deviation of the release point around its place, m"
    )
    randomize_twist: bool = Field(
        True,
        description="Randomize turns the hanging garment about the vertical through the "
        "gripper by a uniform random angle before the release (the wrist's orientation)",
    )
    release_noise_m_s: float = Field(
        0.03,
        ge=0,
        description="Opening a gripper gives the fabric a random velocity (standard deviation, "
        "m/s): a common part and half as much per vertex, as fingers that open unevenly",
    )
    grasp_noise_m: float = Field(
        0.004, ge=0, description="Standard deviation of where a gripper lands around its point"
    )
    grasp_layers: int = Field(
        1,
        ge=1,
        description="Layers of fabric a closing gripper pinches: 1 takes the top layer's vertex "
        "only; n also holds every vertex within the grasp radius down to n - 1/2 layer gaps "
        "under the top (fingers that close at the table take what lies between them)",
    )
    skip_settled_idle: bool = Field(
        True,
        description="While no gripper holds the garment and it has settled, the arms' moves "
        "do not step the physics (nothing touches the cloth, so it lies as it is); the "
        "simulated clock still runs. It halves the cost of a Grasp&Fling, whose approach "
        "and retreat take as long as the fling",
    )
    primitives: PrimitiveParams = PrimitiveParams()

    @property
    def table_center(self) -> np.ndarray:
        return np.array([self.table_size_m[0] / 2, self.table_size_m[1] / 2])


@dataclass
class GripperState:
    """A gripper of the simulated cell: where it is and which vertex it holds, if any."""

    side: Side
    position: np.ndarray
    vertex: int | None = None
    offset: np.ndarray | None = None  # grasped vertex minus gripper position, at the grasp
    # The vertices of the layers under it, pinched along (``grasp_layers``), and theirs.
    under: tuple[int, ...] = ()
    under_offsets: tuple[np.ndarray, ...] = ()

    def held(self) -> list[tuple[int, np.ndarray]]:
        """Every vertex the gripper holds, with its offset from the gripper (none: empty)."""
        if self.vertex is None or self.offset is None:
            return []
        return [(self.vertex, self.offset), *zip(self.under, self.under_offsets, strict=True)]


@dataclass(frozen=True)
class GraspResult:
    """The outcome of closing a gripper: the vertex held, or why nothing is."""

    ok: bool
    vertex: int | None = None
    reason: str = ""


def coverage_area(mesh: GarmentMesh, positions: np.ndarray, cell_m: float = 0.0025) -> float:
    """Area in m² of the union of the mesh's triangles projected on the table (z ignored).

    Rasterised on a grid of ``cell_m``: a cell counts when its centre lies inside a
    triangle, so the estimate has no bias along the outline. Triangles are processed
    together in windows of their bounding-box size.
    """
    tri = positions[mesh.faces][:, :, :2]  # (F, 3, 2)
    lo = tri.reshape(-1, 2).min(axis=0) - cell_m
    cells = np.ceil((tri.reshape(-1, 2).max(axis=0) + cell_m - lo) / cell_m).astype(int)
    covered = np.zeros((cells[1], cells[0]), dtype=bool)
    t_lo = np.floor((tri.min(axis=1) - lo) / cell_m).astype(int)  # (F, 2) first cell
    t_hi = np.ceil((tri.max(axis=1) - lo) / cell_m).astype(int)
    size = int((t_hi - t_lo).max()) + 1
    offsets = np.arange(size)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    orient = np.sign(
        (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    )
    chunk = max(1, 400_000 // (size * size))
    for start in range(0, len(tri), chunk):
        sl = slice(start, start + chunk)
        ix = t_lo[sl, 0, None, None] + offsets[None, None, :]  # (f, 1, s)
        iy = t_lo[sl, 1, None, None] + offsets[None, :, None]  # (f, s, 1)
        px = lo[0] + (ix + 0.5) * cell_m
        py = lo[1] + (iy + 0.5) * cell_m
        inside = np.ones((len(ix), size, size), dtype=bool)
        for u, w in ((a, b), (b, c), (c, a)):
            u, w = u[sl], w[sl]
            edge = (w[:, 0, None, None] - u[:, 0, None, None]) * (py - u[:, 1, None, None]) - (
                w[:, 1, None, None] - u[:, 1, None, None]
            ) * (px - u[:, 0, None, None])
            inside &= edge * orient[sl, None, None] >= 0
        inside &= (ix < cells[0]) & (iy < cells[1])
        f_idx, yy, xx = np.nonzero(inside)
        covered[iy[f_idx, yy, 0], ix[f_idx, 0, xx]] = True
    return float(covered.sum()) * cell_m * cell_m


def cuff_corners(mesh: GarmentMesh) -> tuple[int, int]:
    """The two front-panel vertices at the corners of the garment's right cuff.

    A garment without sleeves (a tank top) gives the two ends of its right armhole edge
    instead (the armpit and the strap). Two points on one sleeve: a poor grasp pair.
    """
    spec = GarmentSpec(**mesh.spec)
    key = _right_half(spec)
    shoulder = max(
        (c.vertex for c in mesh.crossings if c.type == "shoulder"), key=lambda v: mesh.uv[v, 0]
    )
    offset = mesh.uv[shoulder] - key["shoulder"]  # pattern frame to uv (the centring)
    names = ("cuff_top", "cuff_bottom") if "cuff_top" in key else ("armpit", "shoulder")
    front = np.unique(mesh.faces[mesh.face_panel == 0])
    a, b = (
        int(front[np.linalg.norm(mesh.uv[front] - (key[name] + offset), axis=1).argmin()])
        for name in names
    )
    return a, b


class SimWorld:
    """One garment on the table of the simulated cell, with two grippers."""

    def __init__(
        self,
        mesh: GarmentMesh,
        engine: ClothEngine,
        seed: int = 0,
        config: SimWorldConfig | None = None,
    ) -> None:
        self.mesh = mesh
        self.engine = engine
        self.config = config or SimWorldConfig()
        self.rng = np.random.default_rng(seed)
        self.flat_positions = self._flat_reference()
        self.cov_max = coverage_area(mesh, self.flat_positions, self.config.coverage_cell_m)
        # Fabric is only where the vertices are: every point of a triangle lies within
        # h/sqrt(3) of a vertex, so the grasp reaches at least that far on a coarse mesh.
        e = mesh.edges()
        edge = float(np.linalg.norm(mesh.uv[e[:, 1]] - mesh.uv[e[:, 0]], axis=1).mean())
        self.grasp_radius_m = max(self.config.grasp_radius_m, 0.6 * edge)
        centre = self.config.table_center
        half = self.config.home_spread_m / 2
        self.grippers = {
            "left": GripperState(
                "left", np.array([centre[0] - half, centre[1], self.config.home_height_m])
            ),
            "right": GripperState(
                "right", np.array([centre[0] + half, centre[1], self.config.home_height_m])
            ),
        }
        self._substep_debt = 0.0
        self.time_s = 0.0
        self.reset_flat()

    @classmethod
    def from_spec(
        cls,
        spec: GarmentSpec,
        seed: int = 0,
        engine_params: PbdParams | None = None,
        config: SimWorldConfig | None = None,
    ) -> SimWorld:
        """A world with our PBD engine on the garment of ``spec``."""
        mesh = build_garment(spec)
        return cls(mesh, PbdEngine(mesh, engine_params), seed=seed, config=config)

    # --- state ---------------------------------------------------------------------
    def _flat_reference(self) -> np.ndarray:
        """The pattern turned half a turn (neck towards the robot), centred on the table."""
        rest = self.mesh.rest_positions
        flat = np.column_stack([-rest[:, 0], -rest[:, 1], rest[:, 2]])
        flat[:, :2] += self.config.table_center
        return flat

    @property
    def positions(self) -> np.ndarray:
        return self.engine.positions

    def reset_flat(self) -> None:
        """Release both grippers and lay the garment in its flattened reference state.

        The part of a substep that the last trajectory left unsimulated is dropped too, so
        that the same draws from the flat state give the same state in a fresh world and in
        one that has run before.
        """
        for side in SIDES:
            if self.grippers[side].vertex is not None:
                self.release(side)
        self.engine.restart(self.flat_positions)
        self._substep_debt = 0.0

    def coverage(self) -> float:
        """True coverage of the current state, in m² (see ``coverage_area``)."""
        return coverage_area(self.mesh, self.engine.positions, self.config.coverage_cell_m)

    def ncov(self) -> float:
        """Normalised coverage: the coverage over that of the flattened reference."""
        return self.coverage() / self.cov_max

    # --- grippers ------------------------------------------------------------------
    def _gripper(self, side: str) -> GripperState:
        if side not in self.grippers:
            raise ValueError(f"no gripper {side!r}; the grippers are 'left' and 'right'")
        return self.grippers[side]

    def grasp(
        self,
        side: Side,
        xy=None,
        rng: np.random.Generator | None = None,
        *,
        noise: bool | None = None,
    ) -> GraspResult:
        """Close a gripper on the topmost fabric within the grasp radius of a table point.

        With ``xy`` the gripper is brought down onto the fabric there; without it, it
        closes where it is, and holds nothing when it is higher than the fabric under it
        by more than ``grasp_height_tolerance_m``. Among the vertices within the radius,
        the top layer (within half a self-collision distance of the highest) is kept, then
        the one nearest the point: a gripper pinching from above takes the top layer.
        A gripper brought to ``xy`` lands ``grasp_noise_m`` (standard deviation) off it,
        drawn from ``rng`` (the world's own by default); ``noise`` says whether the point
        gets that noise (by default only with ``xy``: a gripper closing where it is takes
        the fabric nearest a point that far off its axis, and stays where it is).
        """
        gripper = self._gripper(side)
        if gripper.vertex is not None:
            return GraspResult(
                False, reason=f"the {side} gripper already holds vertex {gripper.vertex}"
            )
        at_gripper = xy is None
        point = gripper.position[:2] if at_gripper else np.asarray(xy, dtype=float)
        if point.shape != (2,) or not np.all(np.isfinite(point)):
            raise ValueError(f"a grasp point must be a finite (x, y) in metres, got {xy!r}")
        if (not at_gripper if noise is None else noise) and self.config.grasp_noise_m > 0:
            rng = self.rng if rng is None else rng
            point = point + rng.normal(0.0, self.config.grasp_noise_m, 2)
        x = self.engine.positions
        dist = np.linalg.norm(x[:, :2] - point, axis=1)
        near = np.nonzero(dist <= self.grasp_radius_m)[0]
        taken = {v for g in self.grippers.values() for v, _ in g.held()}
        near = np.array([v for v in near if v not in taken], dtype=np.int64)
        if not len(near):
            return GraspResult(
                False,
                reason=f"no fabric within {self.grasp_radius_m:.3f} m of {point.round(3).tolist()}",
            )
        top = x[near, 2].max()
        gap = self.engine.collision_distance
        depth = (self.config.grasp_layers - 0.5) * gap
        pinched = near[x[near, 2] >= top - depth] if self.config.grasp_layers > 1 else ()
        near = near[x[near, 2] >= top - gap / 2]
        vertex = int(near[np.argmin(dist[near])])
        if at_gripper and gripper.position[2] - x[vertex, 2] > self.config.grasp_height_tolerance_m:
            return GraspResult(
                False,
                reason=f"the {side} gripper closed {gripper.position[2] - x[vertex, 2]:.3f} m above the fabric",
            )
        if not at_gripper:
            gripper.position = x[vertex].copy()
        return self._hold(gripper, vertex, [int(v) for v in pinched if v != vertex])

    def grasp_vertex(self, side: Side, vertex: int, *, move: bool = True) -> GraspResult:
        """Bring a gripper onto one given vertex and close it, whatever lies over it.

        For scenes made from ground truth (a fling from the true shoulders, say); a camera-
        driven grasp goes through ``grasp``, which takes the fabric on top. With
        ``move=False`` the gripper stays where it is and holds the vertex at its offset.
        """
        gripper = self._gripper(side)
        vertex = int(vertex)
        if not 0 <= vertex < self.mesh.n_vertices:
            raise ValueError(f"vertex {vertex} is not in the mesh (0..{self.mesh.n_vertices - 1})")
        if gripper.vertex is not None:
            return GraspResult(
                False, reason=f"the {side} gripper already holds vertex {gripper.vertex}"
            )
        if any(v == vertex for g in self.grippers.values() for v, _ in g.held()):
            return GraspResult(False, reason=f"vertex {vertex} is held by the other gripper")
        if move:
            gripper.position = self.engine.positions[vertex].copy()
        return self._hold(gripper, vertex)

    def _hold(self, gripper: GripperState, vertex: int, under: Sequence[int] = ()) -> GraspResult:
        x = self.engine.positions
        gripper.vertex = vertex
        gripper.offset = x[vertex] - gripper.position
        gripper.under = tuple(under)
        gripper.under_offsets = tuple(x[v] - gripper.position for v in under)
        for v in (vertex, *under):
            self.engine.grasp(v)
        return GraspResult(True, vertex=vertex)

    def release(self, side: Side, rng: np.random.Generator | None = None) -> None:
        """Open a gripper; opening an empty gripper does nothing.

        The fabric gets a random velocity of ``release_noise_m_s`` (drawn from ``rng``, the
        world's own by default): one vector for the whole garment and half as much per
        vertex, so that no two releases are alike.
        """
        gripper = self._gripper(side)
        if gripper.vertex is not None:
            for v, _ in gripper.held():
                self.engine.release(v)
            sigma = self.config.release_noise_m_s
            if sigma > 0:
                rng = self.rng if rng is None else rng
                vel = self.engine.velocities
                vel += rng.normal(0.0, sigma, 3) + rng.normal(0.0, sigma / 2, vel.shape)
                self.engine.set_state(self.engine.positions, vel)
        gripper.vertex = None
        gripper.offset = None
        gripper.under, gripper.under_offsets = (), ()

    def surface_height(self, xy) -> float:
        """Height of what a point coming down at table point ``xy`` touches first: the
        highest of the garment's triangles over ``xy`` there, or the table surface (z = 0)."""
        point = np.asarray(xy, dtype=float)
        if point.shape != (2,) or not np.all(np.isfinite(point)):
            raise ValueError(f"a table point must be a finite (x, y) in metres, got {xy!r}")
        tri = self.engine.positions[self.mesh.faces]  # (F, 3, 3)
        a = tri[:, 0]
        e1, e2 = tri[:, 1] - a, tri[:, 2] - a
        d = point - a[:, :2]
        det = e1[:, 0] * e2[:, 1] - e2[:, 0] * e1[:, 1]
        flat = np.abs(det) < 1e-12  # seen edge-on from above: no area over any point
        det = np.where(flat, 1.0, det)
        u = (d[:, 0] * e2[:, 1] - e2[:, 0] * d[:, 1]) / det
        v = (e1[:, 0] * d[:, 1] - d[:, 0] * e1[:, 1]) / det
        over = ~flat & (u >= 0) & (v >= 0) & (u + v <= 1)
        if not over.any():
            return 0.0
        z = a[over, 2] + u[over] * e1[over, 2] + v[over] * e2[over, 2]
        return max(0.0, float(z.max()))

    def contact_force(self, side: Side) -> np.ndarray:
        """Force (3,) in newtons on an empty gripper whose fingertips press on what is under it.

        Upwards, ``contact_force_n``, while the gripper holds nothing and its tool point is
        no higher than ``surface_height`` under it (the fabric does not stop the gripper: it
        reads the force as long as it stays that low); zero otherwise.
        """
        gripper = self._gripper(side)
        z = gripper.position[2]
        if gripper.vertex is not None or (z > 0.0 and z > float(self.engine.positions[:, 2].max())):
            return np.zeros(3)
        if z > self.surface_height(gripper.position[:2]):
            return np.zeros(3)
        return np.array([0.0, 0.0, self.config.contact_force_n])

    def holding(self, side: Side) -> bool:
        return self._gripper(side).vertex is not None

    def grasp_force(self, side: Side) -> np.ndarray:
        """Force (3,) in newtons the garment exerts on a gripper (zero when it holds nothing)."""
        gripper = self._gripper(side)
        if gripper.vertex is None:
            return np.zeros(3)
        if not gripper.under:
            return self.engine.grasp_force(gripper.vertex)
        return np.sum([self.engine.grasp_force(v) for v, _ in gripper.held()], axis=0)

    # --- time ----------------------------------------------------------------------
    def execute(self, traj: DualArmTrajectory, guard: Callable[[], None] | None = None) -> None:
        """Move both grippers along a trajectory, stepping the physics under it.

        The grippers follow the samples linearly interpolated at the engine's substep;
        fractions of a substep are carried over to the next call, so that a controller
        cycle that is not a whole number of substeps keeps time. ``guard``, when given, is
        called before each cycle; what it raises stops the grippers where that cycle starts.
        """
        if guard is not None:
            for i in range(len(traj) - 1):
                guard()
                self.execute(
                    DualArmTrajectory(
                        dt=traj.dt, left=traj.left[i : i + 2], right=traj.right[i : i + 2]
                    )
                )
            return
        held = [g for g in self.grippers.values() if g.vertex is not None]
        for side, path in (("left", traj.left), ("right", traj.right)):
            jump = float(np.linalg.norm(path[0] - self.grippers[side].position))
            if self.grippers[side].vertex is not None and jump > 0.01:
                raise ValueError(
                    f"the trajectory starts {jump:.3f} m away from the {side} gripper, "
                    "which holds the garment"
                )
        dt = self.engine.dt
        carried = self._substep_debt  # the end of the previous trajectory not yet simulated
        total = traj.duration + carried
        steps = math.floor(total / dt + 1e-9)
        self._substep_debt = total - steps * dt
        sample_t = np.arange(len(traj)) * traj.dt
        at = np.clip(np.arange(1, steps + 1) * dt - carried, 0.0, traj.duration)
        paths = {
            side: np.stack([np.interp(at, sample_t, path[:, k]) for k in range(3)], axis=1)
            for side, path in (("left", traj.left), ("right", traj.right))
        }
        if held or not self.config.skip_settled_idle:
            for s in range(steps):
                for gripper in held:
                    for v, offset in gripper.held():
                        self.engine.set_target(v, paths[gripper.side][s] + offset)
                self.engine.step(1)
        else:
            self._step_until_settled(steps)
        self.grippers["left"].position = traj.left[-1].copy()
        self.grippers["right"].position = traj.right[-1].copy()
        for gripper in held:
            # Land exactly on the last sample (the substep grid may stop a fraction short).
            for v, offset in gripper.held():
                self.engine.set_target(v, gripper.position + offset)
        self.time_s += steps * dt

    def _step_until_settled(self, steps: int, chunk: int = 20) -> None:
        """Up to ``steps`` substeps with nothing held: stepped until the garment settles.

        Stepping in chunks is the same as stepping one by one (no target moves). Once the
        engine judges the garment at rest, the rest of the substeps would only add the
        jitter of vertices resting on one another, so they are not simulated.
        """
        done = 0
        while done < steps and not self.engine.is_settled():
            n = min(chunk, steps - done)
            self.engine.step(n)
            done += n

    def hold(self, seconds: float) -> None:
        """Keep the grippers still for a while."""
        samples = max(2, math.ceil(seconds / self.config.cycle_s) + 1)
        traj = DualArmTrajectory.hold(
            self.grippers["left"].position,
            self.grippers["right"].position,
            self.config.cycle_s,
            samples,
        )
        self.execute(traj)

    def settle(self, timeout_s: float | None = None) -> bool:
        """Step until the garment is at rest or ``timeout_s`` passes; True if it settled."""
        timeout = self.config.primitives.fling.settle_timeout_s if timeout_s is None else timeout_s
        chunk = 20
        steps = 0
        while steps * self.engine.dt < timeout:
            self.engine.step(chunk)
            steps += chunk
            if self.engine.is_settled():
                break
        self.time_s += steps * self.engine.dt
        return self.engine.is_settled()

    # --- what Randomize draws and does to the garment -----------------------------
    def random_garment_point(self, rng: np.random.Generator) -> np.ndarray:
        """A point drawn uniformly from the garment's area as seen from above."""
        x = self.engine.positions
        tri = x[self.mesh.faces][:, :, :2]
        u, w = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        area = 0.5 * np.abs(u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0])
        face = rng.choice(len(tri), p=area / area.sum())
        u, v = rng.random(2)
        if u + v > 1:
            u, v = 1 - u, 1 - v
        return tri[face, 0] + u * (tri[face, 1] - tri[face, 0]) + v * (tri[face, 2] - tri[face, 0])

    def turn_about_gripper(self, side: Side, angle: float) -> None:
        """Turn the garment hanging from one gripper about the vertical through it."""
        centre = self.engine.positions[self._gripper(side).vertex]
        c, s = math.cos(angle), math.sin(angle)
        turn = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        x = (self.engine.positions - centre) @ turn.T + centre
        self.engine.set_state(x, self.engine.velocities @ turn.T)

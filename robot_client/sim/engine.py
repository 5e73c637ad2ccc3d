"""Cloth physics of the simulated cell: the ``ClothEngine`` interface and our PBD engine.

``PbdEngine`` is position-based dynamics (Müller et al. 2007) vectorised with numpy and
scipy, following the recipe recorded in ARCHITECTURE.md ("The simulated cell"): substeps
of 1/400 s, a few Jacobi iterations with averaging and over-relaxation over distance
constraints (stretch on every edge, soft bending between the opposite vertices of two
adjacent triangles of one panel, so that the garment folds freely along its sewn edges),
self-collision as a minimum distance between non-neighbouring vertices found by a KD-tree,
Coulomb friction on the table and between layers, air drag, damping and a speed cap.
A grasped vertex is kinematic: it follows its gripper, and the corrections it hands to
its neighbours are summed into the force the garment exerts on that gripper (what the
wrist F/T sensor of the real cell measures). Rest lengths come from the flat pattern
(``GarmentMesh.uv``). The engine draws no random numbers: the same inputs give the same
vertices.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
import scipy.sparse as sp
from pydantic import BaseModel, Field
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from robot_client.sim.garments import LAYER_GAP_PER_EDGE
from robot_client.sim.mesh import GarmentMesh

GRAVITY = np.array([0.0, 0.0, -9.81])


@runtime_checkable
class ClothEngine(Protocol):
    """What the simulated world needs from a cloth engine (ours, MuJoCo, Newton...)."""

    dt: float  # the length of one substep, in seconds
    collision_distance: float  # how far apart layers of fabric lie, in metres

    @property
    def positions(self) -> np.ndarray:
        """Vertex positions (N, 3) in metres, table frame (a copy)."""
        ...

    @property
    def velocities(self) -> np.ndarray:
        """Vertex velocities (N, 3) in m/s (a copy)."""
        ...

    def set_state(self, positions: np.ndarray, velocities: np.ndarray | None = None) -> None:
        """Place the garment (velocities default to zero); grasps are kept."""
        ...

    def restart(self, positions: np.ndarray) -> None:
        """Start anew from ``positions`` at rest: as a fresh engine would, whatever ran before."""
        ...

    def grasp(self, vertex: int) -> None:
        """Make a vertex kinematic at its current position."""
        ...

    def release(self, vertex: int) -> None:
        """Let a grasped vertex go; it keeps the velocity its gripper gave it."""
        ...

    def grasped(self) -> list[int]: ...

    def set_target(self, vertex: int, position: np.ndarray) -> None:
        """Where a grasped vertex is at the end of the next substep."""
        ...

    def grasp_force(self, vertex: int) -> np.ndarray:
        """Force (3,) in newtons that the garment exerts on the gripper holding ``vertex``."""
        ...

    def step(self, n: int = 1) -> None:
        """Advance ``n`` substeps."""
        ...

    def is_settled(self) -> bool:
        """True once every free vertex has been slower than the settle speed for a while."""
        ...


class PbdParams(BaseModel):
    """Parameters of ``PbdEngine``; defaults are the recipe that was measured to work."""

    version: int = 1
    dt: float = Field(1.0 / 400.0, gt=0, description="Substep length, s")
    iterations: int = Field(4, ge=1, description="Jacobi iterations per substep")
    over_relaxation: float = Field(1.5, gt=0, lt=2, description="Jacobi over-relaxation")
    bending_stiffness: float = Field(0.003, ge=0, le=1, description="Per-iteration bending factor")
    areal_density_kg_m2: float = Field(0.16, gt=0, description="Fabric mass per area")
    collision_factor: float = Field(
        LAYER_GAP_PER_EDGE, gt=0, description="Self-collision distance in mean rest edge lengths"
    )
    max_strain: float = Field(
        1.06, gt=1, description="Strain limit: edges longer than this times rest are cut back"
    )
    strain_passes: int = Field(2, ge=0, description="Strain-limit projections per substep")
    collision_margin: float = Field(
        0.3,
        gt=0,
        description="KD-tree search margin in collision distances; the pairs are searched "
        "again once a vertex has moved half of it",
    )
    normals_every: int = Field(4, ge=1, description="Substeps between vertex-normal updates")
    self_friction: float = Field(0.3, ge=0, description="Cloth-on-cloth Coulomb friction")
    table_friction: float = Field(0.8, ge=0, description="Cloth-on-table Coulomb friction")
    table_height_m: float = Field(0.0, description="The table surface")
    damping: float = Field(0.4, ge=0, description="Velocity damping, 1/s")
    air_drag: float = Field(
        1.5,
        ge=0,
        description="Quadratic drag on the normal velocity, 1/m. Solid cloth would be "
        "0.5·rho·Cd/areal density ≈ 4.5 (1.2 kg/m³, Cd 1.2, 0.16 kg/m²); a knit lets air "
        "through, and at 4.5 the fling's swing dies out so that the shirt folds onto its hem "
        "(ncov 0.88 from the flat state, 0.97 at 1.5)",
    )
    max_speed_m_s: float = Field(8.0, gt=0, description="Speed cap of every vertex")
    force_filter_s: float = Field(0.02, gt=0, description="Time constant of the grasp force")
    settle_speed_m_s: float = Field(
        0.02, gt=0, description="Settled when no vertex drifts faster than this..."
    )
    settle_window_s: float = Field(0.2, gt=0, description="...over a window this long")


def _bending_pairs(mesh: GarmentMesh) -> np.ndarray:
    """Opposite vertices (B, 2) of every two triangles of one panel that share an edge."""
    faces = mesh.faces
    edges = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    opposite = np.concatenate([faces[:, 2], faces[:, 0], faces[:, 1]])
    f_idx = np.concatenate([np.arange(len(faces))] * 3)
    edges = np.sort(edges, axis=1)
    order = np.lexsort((edges[:, 1], edges[:, 0]))
    e, o, f = edges[order], opposite[order], f_idx[order]
    same = np.all(e[1:] == e[:-1], axis=1)
    first = np.nonzero(same)[0]
    keep = mesh.face_panel[f[first]] == mesh.face_panel[f[first + 1]]
    pairs = np.stack([o[first[keep]], o[first[keep] + 1]], axis=1)
    return np.sort(pairs, axis=1)


_AXES = np.arange(3)


def _difference_matrix(i: np.ndarray, j: np.ndarray, n: int) -> sp.csr_matrix:
    """Sparse (len(i), n) matrix D with (D @ p)[k] = p[j[k]] - p[i[k]]: the transpose of
    ``_scatter_matrix`` with -1 and +1 (row k holds -1 at column i[k] and +1 at j[k])."""
    return _scatter_matrix(i, j, n, -1.0, 1.0).T


def _scatter_matrix(i: np.ndarray, j: np.ndarray, n: int, at_i, at_j) -> sp.csc_matrix:
    """Sparse (n, len(i)) matrix S whose column k holds ``at_i[k]`` at row i[k] and
    ``at_j[k]`` at row j[k]: (S @ c)[v] sums what the pairs hand vertex v.

    Built in CSC form directly: the collision pairs' matrices are rebuilt often, and the
    COO route sorts what needs no sorting."""
    m = len(i)
    indices = np.empty(2 * m, dtype=np.int64)
    indices[0::2], indices[1::2] = i, j
    data = np.empty(2 * m)
    data[0::2], data[1::2] = at_i, at_j
    return sp.csc_matrix((data, indices, np.arange(0, 2 * m + 1, 2)), shape=(n, m))


class PbdEngine:
    """Vectorised position-based dynamics of one garment (see the module docstring)."""

    def __init__(self, mesh: GarmentMesh, params: PbdParams | None = None) -> None:
        self.mesh = mesh
        self.params = params or PbdParams()
        self.dt = self.params.dt
        n = mesh.n_vertices
        self._n = n
        self._x = mesh.rest_positions.astype(float).copy()
        self._v = np.zeros_like(self._x)
        self._faces = mesh.faces

        uv = mesh.uv
        a, b, c = uv[mesh.faces[:, 0]], uv[mesh.faces[:, 1]], uv[mesh.faces[:, 2]]
        area = 0.5 * np.abs(
            (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
        )
        vertex_area = np.bincount(mesh.faces.ravel(), np.repeat(area / 3, 3), minlength=n)
        self.mass = self.params.areal_density_kg_m2 * vertex_area
        self._inv_mass_free = 1.0 / self.mass

        edges = mesh.edges()
        bend = _bending_pairs(mesh)
        self._ci = np.concatenate([edges[:, 0], bend[:, 0]])
        self._cj = np.concatenate([edges[:, 1], bend[:, 1]])
        self._rest = np.linalg.norm(uv[self._cj] - uv[self._ci], axis=1)
        self._stiffness = np.concatenate(
            [np.ones(len(edges)), np.full(len(bend), self.params.bending_stiffness)]
        )
        # Jacobi averaging over the stretch constraints of a vertex: the bending ones are
        # too soft to need a share of the step, and counting them would halve the stiffness.
        self.n_stretch = len(edges)
        count = np.bincount(edges.ravel(), minlength=n).astype(float)
        self._relax = self.params.over_relaxation / np.maximum(count, 1.0)

        edge_rest = self._rest[: len(edges)]
        self._graph = sp.csr_matrix((edge_rest, (edges[:, 0], edges[:, 1])), shape=(n, n))
        self.collision_distance = self.params.collision_factor * float(edge_rest.mean())
        adjacency = (self._graph > 0).astype(float)
        adjacency = adjacency + adjacency.T
        near = (adjacency + adjacency @ adjacency).tocoo()
        upper = near.row < near.col
        self._excluded = np.unique(near.row[upper].astype(np.int64) * n + near.col[upper])
        self._n_pairs = 0
        self._x_at_rebuild = np.full_like(self._x, np.inf)
        self._substep = 0
        # d = D @ p: the constraint vectors p[j] - p[i] as one sparse product.
        self._difference = _difference_matrix(self._ci, self._cj, n)
        # Vertex normals: the sum of the (area-weighted) normals of the adjacent faces.
        self._face_to_vertex = sp.csr_matrix(
            (
                np.ones(mesh.faces.size),
                (mesh.faces.ravel(), np.repeat(np.arange(len(mesh.faces)), 3)),
            ),
            shape=(n, len(mesh.faces)),
        )
        self._normals = np.zeros((n, 3))

        self._kinematic: dict[int, np.ndarray] = {}  # vertex -> target position
        self._tether: dict[int, np.ndarray] = {}  # vertex -> rest geodesic distance (N,)
        self._force: dict[int, np.ndarray] = {}
        self._update_weights()
        self._restart_settle_window()

    def _restart_settle_window(self) -> None:
        self._window_start = self._x.copy()
        self._window_steps = 0
        self._settled = False

    # --- state ---------------------------------------------------------------------
    @property
    def positions(self) -> np.ndarray:
        return self._x.copy()

    @property
    def velocities(self) -> np.ndarray:
        return self._v.copy()

    @property
    def n_vertices(self) -> int:
        return self._n

    def restart(self, positions: np.ndarray) -> None:
        self.set_state(positions)
        self._substep = 0  # the normals' schedule, as from construction

    def set_state(self, positions: np.ndarray, velocities: np.ndarray | None = None) -> None:
        positions = np.asarray(positions, dtype=float)
        if positions.shape != (self._n, 3) or not np.all(np.isfinite(positions)):
            raise ValueError(f"positions must be finite and ({self._n}, 3), got {positions.shape}")
        velocities = (
            np.zeros_like(positions) if velocities is None else np.asarray(velocities, float)
        )
        if velocities.shape != positions.shape or not np.all(np.isfinite(velocities)):
            raise ValueError(f"velocities must be finite and ({self._n}, 3)")
        self._x = positions.copy()
        self._v = velocities.copy()
        for vertex in self._kinematic:
            self._kinematic[vertex] = self._x[vertex].copy()
        self._x_at_rebuild = np.full_like(self._x, np.inf)
        self._restart_settle_window()

    # --- grasping ------------------------------------------------------------------
    def _check_vertex(self, vertex: int) -> int:
        vertex = int(vertex)
        if not 0 <= vertex < self._n:
            raise ValueError(f"vertex {vertex} is not in the mesh (0..{self._n - 1})")
        return vertex

    def _check_grasped(self, vertex: int) -> int:
        vertex = self._check_vertex(vertex)
        if vertex not in self._kinematic:
            raise ValueError(f"vertex {vertex} is not grasped")
        return vertex

    def grasp(self, vertex: int) -> None:
        vertex = self._check_vertex(vertex)
        self._kinematic[vertex] = self._x[vertex].copy()
        self._force[vertex] = np.zeros(3)
        # Long-range attachment (Kim et al. 2012): no vertex may be farther from the grasp
        # than along the fabric, which keeps hanging cloth from over-stretching under the
        # few iterations of a substep.
        self._tether[vertex] = dijkstra(self._graph, directed=False, indices=vertex)
        self._update_weights()
        self._restart_settle_window()

    def release(self, vertex: int) -> None:
        vertex = self._check_grasped(vertex)
        for table in (self._kinematic, self._force, self._tether):
            del table[vertex]
        self._update_weights()
        self._restart_settle_window()  # a verdict from before the release is stale

    def grasped(self) -> list[int]:
        return sorted(self._kinematic)

    def set_target(self, vertex: int, position: np.ndarray) -> None:
        vertex = self._check_grasped(vertex)
        position = np.asarray(position, dtype=float)
        if position.shape != (3,) or not np.all(np.isfinite(position)):
            raise ValueError(f"a grasp target must be a finite 3-vector, got {position!r}")
        self._kinematic[vertex] = position.copy()

    def grasp_force(self, vertex: int) -> np.ndarray:
        return self._force[self._check_grasped(vertex)].copy()

    def _update_weights(self) -> None:
        """Per-constraint shares of the correction, from the inverse masses (0: kinematic)."""
        kin = np.fromiter(self._kinematic, dtype=np.int64, count=len(self._kinematic))
        w = self._inv_mass_free.copy()
        w[kin] = 0.0
        self._w = w
        self._kin = kin
        self._free = np.ones(self._n, dtype=bool)
        self._free[kin] = False
        wi, wj = w[self._ci], w[self._cj]
        total = wi + wj
        with np.errstate(divide="ignore", invalid="ignore"):
            share_i = np.where(total > 0, wi / total, 0.0) * self._stiffness
            share_j = np.where(total > 0, wj / total, 0.0) * self._stiffness
        # Δp = M @ c with c = (|d| - rest) d/|d| per constraint: every vertex gets the
        # over-relaxed mean of its corrections (Jacobi with averaging, Macklin et al. 2014).
        rows = np.concatenate([self._ci, self._cj])
        cols = np.concatenate([np.arange(len(self._ci))] * 2)
        vals = np.concatenate([share_i, -share_j]) * self._relax[rows]
        self._solve_matrix = sp.csr_matrix((vals, (rows, cols)), shape=(self._n, len(self._ci)))
        # The corrections that constraints to a grasped vertex hand its free neighbours are
        # the gripper's pull on the garment: G @ c sums them, mass-weighted, per grasp.
        is_kin = ~self._free
        ki, kj = is_kin[self._ci], is_kin[self._cj]
        force_rows = np.nonzero(ki ^ kj)[0]
        grip = np.where(ki, self._ci, self._cj)[force_rows]
        free_end = np.where(ki, self._cj, self._ci)[force_rows]
        at_i = free_end == self._ci[force_rows]
        coefficient = np.where(at_i, share_i[force_rows], -share_j[force_rows])
        vals = coefficient * self._relax[free_end] * self.mass[free_end]
        self._x_at_rebuild = np.full((self._n, 3), np.inf)  # the pair operators hold shares too
        self._kin_sorted = np.sort(kin)
        slot = np.searchsorted(self._kin_sorted, grip)
        self._force_matrix = sp.csr_matrix(
            (vals, (slot, force_rows)), shape=(len(kin), len(self._ci))
        )
        # Both in one product: the first n rows move the vertices, the rest pull the grippers.
        self._solve_and_force = sp.vstack([self._solve_matrix, self._force_matrix], format="csr")

    # --- dynamics ------------------------------------------------------------------
    def _refresh_normals(self, p: np.ndarray) -> None:
        f = self._faces
        face_n = np.cross(p[f[:, 1]] - p[f[:, 0]], p[f[:, 2]] - p[f[:, 0]])
        vn = self._face_to_vertex @ face_n
        self._normals = vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-12)

    def _rebuild_pairs(self, p: np.ndarray) -> None:
        """Candidate self-collision pairs within the distance plus the search margin.

        Between searches, the operators of the pairs are kept as sparse matrices, so each
        substep's collision pass is a few sparse products.
        """
        margin = self.params.collision_margin * self.collision_distance
        pairs = cKDTree(p).query_pairs(self.collision_distance + margin, output_type="ndarray")
        pairs = np.sort(pairs.astype(np.int64).reshape(-1, 2), axis=1)
        if len(pairs) and len(self._excluded):
            keys = pairs[:, 0] * self._n + pairs[:, 1]
            pos = np.minimum(np.searchsorted(self._excluded, keys), len(self._excluded) - 1)
            pairs = pairs[self._excluded[pos] != keys]
        i, j = pairs[:, 0], pairs[:, 1]
        wi, wj = self._w[i], self._w[j]
        total = wi + wj
        with np.errstate(divide="ignore", invalid="ignore"):
            share_i = np.where(total > 0, wi / total, 0.0)
            share_j = np.where(total > 0, wj / total, 0.0)
        self._pair_difference = _difference_matrix(i, j, self._n)
        self._pair_scatter = _scatter_matrix(i, j, self._n, -share_i, share_j)
        self._pair_incidence = _scatter_matrix(i, j, self._n, 1.0, 1.0)
        self._n_pairs = len(pairs)
        self._x_at_rebuild = p.copy()

    def _needs_rebuild(self, p: np.ndarray) -> bool:
        """Whether some pair may have come within the collision distance unseen.

        The pairs depend only on differences of positions, so a motion shared by the whole
        garment (a fling carries all of it) changes none: only the motion relative to the
        garment's mean counts. Two vertices that each moved less than half the margin
        relative to it came closer by less than the margin.
        """
        if np.isinf(self._x_at_rebuild[0, 0]):  # no search since the state was set
            return True
        moved = p - self._x_at_rebuild
        moved -= moved.mean(axis=0)
        limit = 0.5 * self.params.collision_margin * self.collision_distance
        return bool(np.einsum("ij,ij->i", moved, moved).max() > limit * limit)

    def _solve_distances(self, p: np.ndarray, pull: np.ndarray) -> np.ndarray:
        """One Jacobi sweep over the stretch and bending constraints; adds the grippers' pull."""
        d = self._difference @ p
        length = np.sqrt(np.einsum("ij,ij->i", d, d))
        c = d * ((length - self._rest) / np.maximum(length, 1e-12))[:, None]
        if not len(self._kin):
            return p + self._solve_matrix @ c
        out = self._solve_and_force @ c
        pull += out[self._n :]
        return p + out[: self._n]

    def _solve_tethers(self, p: np.ndarray, pull: np.ndarray) -> np.ndarray:
        """Project every free vertex back inside the fabric distance of each grasp."""
        for slot, vertex in enumerate(self._kin_sorted):
            anchor = self._kinematic[int(vertex)]
            d = p - anchor
            dist = np.sqrt(np.einsum("ij,ij->i", d, d))
            reach = self._tether[int(vertex)]
            over = (dist > reach) & self._free
            if over.any():
                delta = d[over] * ((reach[over] - dist[over]) / dist[over])[:, None]
                p[over] += delta
                pull[slot] += (self.mass[over, None] * delta).sum(axis=0)
        return p

    def _collide_self(self, p: np.ndarray) -> np.ndarray:
        """Push apart non-neighbouring vertices closer than the collision distance."""
        if not self._n_pairs:
            return p
        # One product gives each pair's difference (d) and its motion in this substep (rel).
        both = self._pair_difference @ np.hstack([p, p - self._x])
        d, rel = both[:, :3], both[:, 3:]
        dist = np.sqrt(np.einsum("ij,ij->i", d, d))
        depth = np.maximum(self.collision_distance - dist, 0.0)
        if not depth.any():
            return p
        # Coincident vertices have no direction between them: part them vertically.
        n = np.where(dist[:, None] > 1e-9, d / np.maximum(dist, 1e-12)[:, None], [0.0, 0.0, 1.0])
        # Friction between layers: the relative sliding of the pair in this substep is
        # cut by at most mu times the normal correction (Coulomb, at position level).
        rel_t = rel - np.einsum("ij,ij->i", rel, n)[:, None] * n
        slide = np.sqrt(np.einsum("ij,ij->i", rel_t, rel_t))
        cut = np.minimum(1.0, self.params.self_friction * depth / np.maximum(slide, 1e-12))
        move = depth[:, None] * n - cut[:, None] * rel_t
        count = self._pair_incidence @ (depth > 0).astype(float)
        return p + (self._pair_scatter @ move) / np.maximum(count, 1.0)[:, None]

    def _limit_strain(self, p: np.ndarray) -> np.ndarray:
        """Cut every edge stretched beyond ``max_strain`` back to it (Provot 1995).

        A few Jacobi iterations leave some edges long where collisions or friction hold the
        fabric; this last projection keeps the fabric from looking stretched at rest.
        """
        e = slice(0, self.n_stretch)
        d = p[self._cj[e]] - p[self._ci[e]]
        length = np.sqrt(np.einsum("ij,ij->i", d, d))
        limit = self.params.max_strain * self._rest[e]
        over = np.nonzero(length > limit)[0]
        if not len(over):
            return p
        i, j = self._ci[over], self._cj[over]
        c = d[over] * ((length[over] - limit[over]) / length[over])[:, None]
        wi, wj = self._w[i], self._w[j]
        total = np.maximum(wi + wj, 1e-300)
        idx = np.concatenate([i, j])
        corr = np.concatenate([(wi / total)[:, None] * c, -(wj / total)[:, None] * c])
        count = np.maximum(np.bincount(idx, minlength=self._n), 1).astype(float)
        # One bincount over the flattened (vertex, axis) slots sums each axis in the order
        # of three per-axis bincounts.
        slots = (3 * idx[:, None] + _AXES).ravel()
        delta = np.bincount(slots, corr.ravel(), minlength=3 * self._n).reshape(self._n, 3)
        return p + delta / count[:, None]

    def _collide_table(self, p: np.ndarray) -> np.ndarray:
        floor = self.params.table_height_m
        below = np.nonzero(p[:, 2] < floor)[0]
        if not len(below):
            return p
        depth = floor - p[below, 2]
        p[below, 2] = floor
        # Coulomb friction at position level: the slide of this substep is cut by at most
        # mu times the depth the table pushed back.
        slide = p[below, :2] - self._x[below, :2]
        length = np.sqrt(np.einsum("ij,ij->i", slide, slide))
        cut = np.minimum(1.0, self.params.table_friction * depth / np.maximum(length, 1e-12))
        p[below, :2] -= cut[:, None] * slide
        return p

    def step(self, n: int = 1) -> None:
        prm = self.params
        dt = prm.dt
        kin, free = self._kin_sorted, self._free
        targets = np.array([self._kinematic[int(k)] for k in kin]).reshape(-1, 3)
        decay = np.exp(-dt / prm.force_filter_s)
        damping = max(0.0, 1.0 - prm.damping * dt)
        weight = self.mass[kin, None] * GRAVITY
        for _ in range(int(n)):
            if self._needs_rebuild(self._x):
                self._rebuild_pairs(self._x)
            if self._substep % prm.normals_every == 0:
                self._refresh_normals(self._x)
            self._substep += 1
            v = self._v
            v[free] += GRAVITY * dt
            v *= damping
            normals = self._normals
            vn = np.einsum("ij,ij->i", v, normals)[:, None]
            # Quadratic drag on the normal velocity, integrated implicitly (stable at any speed).
            v -= vn * normals * (1.0 - 1.0 / (1.0 + prm.air_drag * dt * np.abs(vn)))
            speed = np.sqrt(np.einsum("ij,ij->i", v, v))[:, None]
            v *= np.minimum(1.0, prm.max_speed_m_s / np.maximum(speed, 1e-12))

            p = self._x + v * dt
            p[kin] = targets
            pull = np.zeros((len(kin), 3))
            for _ in range(prm.iterations):
                p = self._collide_self(p)
                p = self._solve_distances(p, pull)
            p = self._solve_tethers(p, pull)
            p = self._collide_table(p)
            # After the friction, so that fabric held by the table still gets its length back.
            for _ in range(prm.strain_passes):
                p = self._limit_strain(p)
            np.maximum(p[:, 2], prm.table_height_m, out=p[:, 2])
            p[kin] = targets

            self._v = (p - self._x) / dt
            self._x = p
            # The garment pulls each gripper back by the momentum the gripper gave it, and
            # the gripper carries the weight of the vertex it holds.
            raw = -pull / (dt * dt) + weight
            for slot, vertex in enumerate(kin):
                force = self._force[int(vertex)]
                force *= decay
                force += (1.0 - decay) * raw[slot]
            self._window_steps += 1
            if self._window_steps * dt >= prm.settle_window_s:
                self._judge_settled()

    def _judge_settled(self) -> None:
        """Settled: no free vertex drifted farther than the settle speed allows over a window.

        Net drift over a window, not the instantaneous speed, so that the small jitter of
        vertices resting on one another does not count as motion.
        """
        prm = self.params
        drift = self._x[self._free] - self._window_start[self._free]
        moved = float(np.sqrt(np.einsum("ij,ij->i", drift, drift).max(initial=0.0)))
        self._settled = moved < prm.settle_speed_m_s * self._window_steps * prm.dt
        self._window_start = self._x.copy()
        self._window_steps = 0

    def is_settled(self) -> bool:
        return self._settled

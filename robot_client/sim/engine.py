"""Cloth physics of the simulated cell: the ``ClothEngine`` interface and our PBD engine.

``PbdEngine`` is position-based dynamics (Müller et al. 2007), its substep compiled by
numba (``pbd_kernels``), its set-up and pair search in numpy and scipy, following the
recipe of docs/sim.md (its physics half): substeps of 1/400 s, a few Jacobi iterations
with averaging and over-relaxation over distance constraints (stretch on every edge, soft
bending between the opposite vertices of two adjacent triangles of one panel, so that the
garment folds freely along its sewn edges),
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

from robot_client.sim import pbd_kernels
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
        0.6,
        gt=0,
        description="KD-tree search margin in collision distances; the pairs are searched "
        "again once a vertex has moved half of it relative to the garment's mean motion. "
        "It changes only the cost, not the physics (bench/fling_cost.py --set "
        "engine.collision_margin=M)",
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
        "(docs/sim.md)",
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


class PbdEngine:
    """Position-based dynamics of one garment (see the module docstring)."""

    def __init__(self, mesh: GarmentMesh, params: PbdParams | None = None) -> None:
        self.mesh = mesh
        self.params = params or PbdParams()
        self.dt = self.params.dt
        n = mesh.n_vertices
        self._n = n
        self._x = mesh.rest_positions.astype(float).copy()
        self._v = np.zeros_like(self._x)
        self._faces = np.ascontiguousarray(mesh.faces, dtype=np.int64)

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
        self._pairs = np.zeros((2, 0), dtype=np.int64)
        self._pair_shares = np.zeros((2, 0))
        self._x_at_rebuild = np.full_like(self._x, np.inf)
        self._substep = 0
        self._normals = np.zeros((n, 3))
        self._ci = np.ascontiguousarray(self._ci, dtype=np.int64)
        self._cj = np.ascontiguousarray(self._cj, dtype=np.int64)
        # Work arrays of the substep.
        self._p = np.zeros((n, 3))
        self._dp = np.zeros((n, 3))
        self._count = np.zeros(n)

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
        self._free = np.ones(self._n, dtype=bool)
        self._free[kin] = False
        wi, wj = w[self._ci], w[self._cj]
        total = wi + wj
        with np.errstate(divide="ignore", invalid="ignore"):
            share_i = np.where(total > 0, wi / total, 0.0) * self._stiffness
            share_j = np.where(total > 0, wj / total, 0.0) * self._stiffness
        # Every vertex gets the over-relaxed mean of its corrections (Jacobi with
        # averaging, Macklin et al. 2014): a constraint hands its ends these shares of it.
        self._coef_i = share_i * self._relax[self._ci]
        self._coef_j = share_j * self._relax[self._cj]
        self._kin_sorted = np.sort(kin)
        # A grasped vertex's slot in the grippers' pull (-1: free).
        self._slot_of = np.full(self._n, -1, dtype=np.int64)
        self._slot_of[self._kin_sorted] = np.arange(len(kin))
        self._tether_matrix = np.array(
            [self._tether[int(k)] for k in self._kin_sorted], dtype=float
        ).reshape(len(kin), self._n)
        self._x_at_rebuild = np.full((self._n, 3), np.inf)  # the pairs' shares hold weights too

    # --- dynamics ------------------------------------------------------------------
    def _refresh_normals(self, p: np.ndarray) -> None:
        """Unit vertex normals: the sum of the area-weighted normals of the adjacent faces."""
        pbd_kernels.vertex_normals(p, self._faces, self._normals)

    def _rebuild_pairs(self, p: np.ndarray) -> None:
        """Candidate self-collision pairs within the distance plus the search margin.

        Between searches the pairs and their shares by inverse mass are kept, so each
        substep's collision pass is one loop over them.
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
        self._pairs = np.ascontiguousarray(pairs.T)
        self._pair_shares = np.ascontiguousarray(np.stack([share_i, share_j]))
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
        limit = 0.5 * self.params.collision_margin * self.collision_distance
        return bool(pbd_kernels.moved_beyond(p, self._x_at_rebuild, limit * limit))

    def step(self, n: int = 1) -> None:
        prm = self.params
        kin = self._kin_sorted
        targets = np.array([self._kinematic[int(k)] for k in kin], dtype=float).reshape(-1, 3)
        decay = np.exp(-prm.dt / prm.force_filter_s)
        damping = max(0.0, 1.0 - prm.damping * prm.dt)
        weight = self.mass[kin, None] * GRAVITY
        scalars = np.array(
            [
                prm.dt,
                GRAVITY[2],
                damping,
                prm.air_drag,
                prm.max_speed_m_s,
                self.collision_distance,
                prm.self_friction,
                prm.table_friction,
                prm.table_height_m,
                prm.max_strain,
            ]
        )
        pull = np.zeros((len(kin), 3))
        forces = [self._force[int(k)] for k in kin]
        for _ in range(int(n)):
            if self._needs_rebuild(self._x):
                self._rebuild_pairs(self._x)
            if self._substep % prm.normals_every == 0:
                self._refresh_normals(self._x)
            self._substep += 1
            pbd_kernels.substep(
                self._x,
                self._v,
                self._normals,
                self._free,
                kin,
                targets,
                self.mass,
                self._w,
                self._ci,
                self._cj,
                self._rest,
                self._coef_i,
                self._coef_j,
                self._slot_of,
                self.n_stretch,
                self._tether_matrix,
                self._pairs[0],
                self._pairs[1],
                self._pair_shares[0],
                self._pair_shares[1],
                scalars,
                prm.iterations,
                prm.strain_passes,
                pull,
                self._p,
                self._dp,
                self._count,
            )
            # The garment pulls each gripper back by the momentum the gripper gave it, and
            # the gripper carries the weight of the vertex it holds.
            raw = -pull / (prm.dt * prm.dt) + weight
            for slot, force in enumerate(forces):
                force *= decay
                force += (1.0 - decay) * raw[slot]
            self._window_steps += 1
            if self._window_steps * prm.dt >= prm.settle_window_s:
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

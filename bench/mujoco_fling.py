"""Cross-check of our PBD fling against MuJoCo's flex cloth: the same garment, start state,
grasped vertices and gripper paths, and the coverage each engine ends with.

For each seed: Randomize with our world (``bench/grasp_choice.py``'s start state), then a
Grasp&Fling from the top layer at the two shoulder crossings with our engine, recording
which vertices the grippers held and where they were at every substep, and when they
opened. MuJoCo (optional extra ``mujoco``, never the cell's engine) then starts from the
same vertex positions, holds the same two vertices with ``connect`` constraints to mocap
bodies that follow the recorded paths, releases them at the same times and settles.
Both final states are measured with ``robot_client.sim.world.coverage_area``.

The MuJoCo garment is a ``flexcomp`` of our mesh (dim 2, the same triangles and mass),
its edges held by equality constraints (inextensible, like our strain limit), contact
radius 0.4 of our layer gap, self-collision on, table friction 0.8 and cloth friction
0.3 as ours. MuJoCo applies no air drag to a flex (its fluid model acts on bodies with
geoms), so it runs without; bending comes from the flex's own stiffness alone.

    nice -n 15 .venv/bin/python bench/mujoco_fling.py --seeds 0 1 2 [--edge-length 0.06]
"""

from __future__ import annotations

import argparse
import importlib.util
import time
from pathlib import Path

import numpy as np

from robot_client.sim.engine import PbdEngine
from robot_client.sim.garments import GarmentSpec
from robot_client.sim.world import SimWorld, coverage_area

_GC = importlib.util.spec_from_file_location(
    "grasp_choice", Path(__file__).with_name("grasp_choice.py")
)
grasp_choice = importlib.util.module_from_spec(_GC)
_GC.loader.exec_module(grasp_choice)


# Contact radius of a MuJoCo flex vertex in our layer gaps: a little under half, so that
# layers lying at our gap do not start in contact.
RADIUS_SHARE = 0.4


class RecordingEngine(PbdEngine):
    """Our engine, keeping the grasp targets of every substep and the releases."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.recording = False
        self.log: list[dict] = []  # per substep: {vertex: target}
        self.events: list[tuple[int, str, int]] = []  # (substep, "grasp"/"release", vertex)

    def grasp(self, vertex: int) -> None:
        super().grasp(vertex)
        if self.recording:
            self.events.append((len(self.log), "grasp", int(vertex)))

    def release(self, vertex: int) -> None:
        super().release(vertex)
        if self.recording:
            self.events.append((len(self.log), "release", int(vertex)))

    def step(self, n: int = 1) -> None:
        for _ in range(int(n)):
            if self.recording:
                self.log.append({v: t.copy() for v, t in self._kinematic.items()})
            super().step(1)


def mujoco_model(world: SimWorld, x0: np.ndarray, held: list[int], dt: float):
    import mujoco

    mesh, engine = world.mesh, world.engine
    radius = RADIUS_SHARE * engine.collision_distance
    x0 = x0 + np.array([0.0, 0.0, radius])  # MuJoCo's contact surface is the vertex radius
    points = " ".join(f"{v:.6f}" for v in x0.ravel())
    elements = " ".join(str(int(i)) for i in mesh.faces.ravel())
    mass = float(engine.mass.sum())
    prm = engine.params
    mocaps = "".join(
        f'<body name="grip{k}" mocap="true" pos="{x0[v, 0]:.6f} {x0[v, 1]:.6f} {x0[v, 2]:.6f}"/>'
        for k, v in enumerate(held)
    )
    connects = "".join(
        f'<connect name="hold{k}" body1="grip{k}" body2="cloth_{v}" anchor="0 0 0" '
        f'solref="0.005 1"/>'
        for k, v in enumerate(held)
    )
    cx, cy = world.config.table_center
    xml = f"""
<mujoco>
  <option timestep="{dt}" gravity="0 0 -9.81" integrator="implicitfast" cone="elliptic"/>
  <size memory="400M"/>
  <worldbody>
    <geom type="plane" size="3 3 0.1" pos="{cx} {cy} {prm.table_height_m}"
          friction="{prm.table_friction} 0.005 0.0001"/>
    {mocaps}
    <flexcomp name="cloth" type="direct" dim="2" radius="{radius:.5f}" mass="{mass:.6f}"
              point="{points}" element="{elements}">
      <edge equality="true" damping="0.002"/>
      <contact selfcollide="auto" internal="false" condim="3"
               friction="{prm.self_friction} 0.005 0.0001"/>
    </flexcomp>
  </worldbody>
  <equality>{connects}</equality>
</mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    return model, mujoco.MjData(model)


def replay(world: SimWorld, x0: np.ndarray, engine: RecordingEngine, settle_s: float, dt: float):
    """MuJoCo from ``x0`` along the recorded grasps; the final vertex positions (N, 3)."""
    import mujoco

    held = sorted({v for _, kind, v in engine.events if kind == "grasp"})
    model, data = mujoco_model(world, x0, held, dt)
    first_body = model.body("cloth_0").id
    vertex_body = np.arange(world.mesh.n_vertices) + first_body
    slot = {v: model.equality(f"hold{k}").id for k, v in enumerate(held)}
    mocap = {v: k for k, v in enumerate(held)}
    lift = np.array([0.0, 0.0, RADIUS_SHARE * world.engine.collision_distance])
    release_at = {v: s for s, kind, v in engine.events if kind == "release"}
    substeps = len(engine.log)
    pbd_dt = engine.dt
    total = substeps * pbd_dt + settle_s
    t = 0.0
    while t < total:
        s = min(int(t / pbd_dt), substeps - 1)
        targets = engine.log[s]
        for v, k in slot.items():
            if v in targets:
                data.mocap_pos[mocap[v]] = targets[v] + lift
            data.eq_active[k] = int(v in targets and s < release_at.get(v, substeps))
        mujoco.mj_step(model, data)
        t += dt
        if not np.all(np.isfinite(data.xpos[vertex_body])):
            raise RuntimeError("MuJoCo diverged")
    return data.xpos[vertex_body] - lift


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", required=True)
    parser.add_argument("--garment", default="tshirt")
    parser.add_argument("--edge-length", type=float, default=0.06)
    parser.add_argument("--mujoco-dt", type=float, default=0.002)
    parser.add_argument("--settle-s", type=float, default=2.0)
    args = parser.parse_args(argv)

    spec = GarmentSpec.for_kind(args.garment, edge_length_m=args.edge_length)
    rows = []
    for seed in args.seeds:
        world = SimWorld.from_spec(spec, seed=seed)
        mesh = world.mesh
        engine = RecordingEngine(mesh, world.engine.params)
        world = SimWorld(mesh, engine, seed=seed)
        world.rng = np.random.default_rng(seed)
        x0 = grasp_choice._start_state(world, seed)
        start = world.ncov()
        engine.recording = True
        t0 = time.perf_counter()
        grasp_choice._fling(world, "shoulders", np.random.default_rng(seed))
        pbd_s = time.perf_counter() - t0
        ours = world.ncov()
        t0 = time.perf_counter()
        final = replay(world, x0, engine, args.settle_s, args.mujoco_dt)
        mj_s = time.perf_counter() - t0
        theirs = coverage_area(mesh, final, world.config.coverage_cell_m) / world.cov_max
        rest = mesh.edges()
        strain = np.linalg.norm(final[rest[:, 1]] - final[rest[:, 0]], axis=1) / np.linalg.norm(
            mesh.uv[rest[:, 1]] - mesh.uv[rest[:, 0]], axis=1
        )
        rows.append((seed, start, ours, theirs))
        print(
            f"seed {seed}: start {start:.3f}, PBD {ours:.3f} ({pbd_s:.1f} s), MuJoCo {theirs:.3f} "
            f"({mj_s:.1f} s, max strain {strain.max():.2f}, lowest z {final[:, 2].min():.3f} m)",
            flush=True,
        )
    a = np.array(rows)
    d = a[:, 3] - a[:, 2]
    print(
        f"{args.garment}, {mesh.n_vertices} vertices, {len(rows)} seeds: PBD mean {a[:, 2].mean():.3f}, "
        f"MuJoCo mean {a[:, 3].mean():.3f}, MuJoCo − PBD {d.mean():+.3f} ± {d.std(ddof=1) if len(d) > 1 else 0:.3f}, "
        f"correlation {np.corrcoef(a[:, 2], a[:, 3])[0, 1] if len(d) > 2 else float('nan'):.2f}"
    )


if __name__ == "__main__":
    main()

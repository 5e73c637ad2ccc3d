"""The synthetic dataset writer: simulated scenes written in the SFEM dataset format.

It writes exactly the layout of docs/DATASET.md (``dataset.json``, ``images/``, ``labels/``,
``masks/``) and, per garment, its flattened reference under ``references/`` (the goal
mask and cov_max, the denominator of ncov, paper eq. 7). Work is cut into episodes: one
garment (kind, size, look, camera) taken through a few states (randomized, then after
each fling), one image per state. Episodes run in worker processes with a progress bar;
an episode whose label files all exist is skipped, so an interrupted run resumes where
it stopped, and each file is written to a temporary name and renamed, so a label file is
never seen half-written. The format's models are the contract's (``sis_contract.dataset``),
the same the service reads the files with.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Iterator
from pathlib import Path
from typing import ClassVar, Literal, Protocol, cast

import numpy as np
from PIL import Image
from pydantic import BaseModel, Field, ValidationError
from tqdm import tqdm

from robot_client.sim.appearance import sample_appearance
from robot_client.sim.camera import Camera, CameraJitter, overhead_camera
from robot_client.sim.labels import SceneLabels, scene_labels
from robot_client.sim.mesh import GarmentMesh
from robot_client.sim.render import rasterize, render_scene
from sis_contract.dataset import (
    CrossingItem,
    DatasetError,
    DatasetInfo,
    ImageLabels,
    SegmentItem,
    read_labels,
)
from sis_contract.files import atomic_write_bytes, describe_validation_error

SIM_META_VERSION: Literal[1] = 1


# --- the simulator's own files and label meta (the format itself: sis_contract.dataset) ---
class CoverageMeta(BaseModel):
    true_m2: float = Field(description="Area of the garment seen from above, from the mesh")
    cov_max_m2: float = Field(description="The same for the flattened reference")
    ncov: float = Field(description="true_m2 / cov_max_m2 (paper, eq. 7)")
    mask_px: int
    cov_max_px: int = Field(description="Goal mask pixels from this image's camera")


class SimMeta(BaseModel):
    """``meta`` of a simulated label file: what made the image."""

    version: Literal[1] = SIM_META_VERSION
    source: Literal["sis-sim"] = "sis-sim"
    garment_id: str
    category: str
    garment_spec: dict
    seed: int
    state: str
    coverage: CoverageMeta
    camera: dict
    look: dict


class GarmentReference(BaseModel):
    """``references/GARMENT.json``: the flattened goal configuration of one garment."""

    version: Literal[1] = 1
    garment_id: str
    category: str
    garment_spec: dict
    cov_max_m2: float
    cov_max_px: int
    goal_mask: str
    camera: dict


class WriterConfig(BaseModel):
    """How a dataset is made; kept as ``sis-sim.json`` beside ``dataset.json``."""

    version: Literal[1] = 1
    name: str = "sis-sim"
    n_images: int = Field(gt=0)
    garments: list[str] = Field(min_length=1)
    seed: int = 0
    workers: int = Field(2, ge=1)
    imgsz: int = Field(640, ge=64, le=4096)
    edge_length_m: float = Field(0.04, gt=0.005, description="Mesh resolution of the physics")
    renders_per_state: int = Field(
        1,
        ge=1,
        le=8,
        description="Images of each physics state: the first with the episode's look and "
        "camera, each further one with a new look (fabric, print, table, light) and camera",
    )

    # A resumed run must make the same items; only the count and the workers may change.
    RESUMABLE_CHANGES: ClassVar[frozenset[str]] = frozenset({"n_images", "workers"})


# --- where scenes come from -------------------------------------------------------------
class SceneSource(Protocol):
    """The physics side of the writer: garments and the states they are taken through."""

    states_per_garment: int

    def garment(self, kind: str, rng: np.random.Generator, edge_length_m: float) -> GarmentMesh: ...

    def flat(self, mesh: GarmentMesh) -> tuple[np.ndarray, float]:
        """The flattened reference positions (N, 3) and their true coverage in m²."""
        ...

    def states(
        self, mesh: GarmentMesh, rng: np.random.Generator
    ) -> Iterator[tuple[str, np.ndarray, float]]:
        """Yields (state name, positions (N, 3), true coverage m²) ``states_per_garment`` times."""
        ...


class WorldSource:
    """Scenes from the simulated cell's physics: Randomize, then Grasp&Fling twice.

    A share ``shoulder_share`` of the flings grasp both shoulders (a good pair), the
    others two random points of the garment, so the data holds crumpled, half-spread and
    nearly flat states.
    """

    states_per_garment = 3

    def __init__(self, shoulder_share: float = 0.5) -> None:
        if not 0.0 <= shoulder_share <= 1.0:
            raise ValueError(f"shoulder_share {shoulder_share} is outside [0, 1]")
        self.shoulder_share = shoulder_share

    def garment(self, kind: str, rng: np.random.Generator, edge_length_m: float) -> GarmentMesh:
        from robot_client.sim.garments import GarmentKind, GarmentSpec, build_garment

        # for_kind refuses a kind it does not know, with the known ones in its message
        spec = GarmentSpec.for_kind(
            cast(GarmentKind, kind),
            size=float(rng.uniform(0.85, 1.15)),
            edge_length_m=edge_length_m,
        )
        return build_garment(spec)

    def _world(self, mesh: GarmentMesh, seed: int):
        from robot_client.sim.engine import PbdEngine
        from robot_client.sim.world import SimWorld

        return SimWorld(mesh, PbdEngine(mesh), seed=seed)

    def flat(self, mesh: GarmentMesh) -> tuple[np.ndarray, float]:
        world = self._world(mesh, 0)
        return world.flat_positions.copy(), float(world.cov_max)

    def states(
        self, mesh: GarmentMesh, rng: np.random.Generator
    ) -> Iterator[tuple[str, np.ndarray, float]]:
        from robot_client.sim.cell import SimCell

        world = self._world(mesh, int(rng.integers(2**31)))
        sim = SimCell.around(world)  # the real cell's primitives on this world
        sim.crumple(rng=rng)
        yield "random", world.positions.copy(), world.coverage()
        shoulders = [c.vertex for c in mesh.crossings if c.type == "shoulder"]
        for k in range(1, self.states_per_garment):
            if len(shoulders) == 2 and rng.random() < self.shoulder_share:
                # the shoulder vertices themselves: after a drop, the fabric on top at their
                # table position is often another layer
                sim.fling(vertices=(shoulders[0], shoulders[1]))
            else:
                sim.fling(world.random_garment_point(rng), world.random_garment_point(rng))
            yield f"fling{k}", world.positions.copy(), world.coverage()


def episode_camera(centre_xy: np.ndarray, rng: np.random.Generator) -> Camera:
    """The nominal camera of an episode: over the garment, as high and tilted as the real cell's."""
    return overhead_camera(
        target_xy=tuple(np.asarray(centre_xy) + rng.normal(0, 0.05, 2)),
        height_m=float(rng.uniform(1.1, 1.5)),
        # mostly near-overhead like the aRTF photographs, sometimes as oblique as the SIS cell's
        tilt_deg=float(rng.uniform(0, 22) if rng.random() < 0.7 else rng.uniform(22, 40)),
        yaw_deg=float(rng.uniform(-6, 6)),
        view_width_m=float(rng.uniform(0.9, 1.4)),
        roll_deg=float(rng.normal(0, 2)),
    )


def _camera_dict(camera: Camera) -> dict:
    return {
        "eye": list(camera.eye),
        "target": list(camera.target),
        "fov_deg": camera.fov_deg,
        "roll_deg": camera.roll_deg,
    }


# --- writing ----------------------------------------------------------------------------
def _png_bytes(array: np.ndarray) -> bytes:
    from io import BytesIO

    buf = BytesIO()
    Image.fromarray(array).save(buf, format="PNG")
    return buf.getvalue()


def label_file(name: str, labels: SceneLabels, imgsz: int, meta: SimMeta) -> ImageLabels:
    return ImageLabels(
        image=f"images/{name}.png",
        width=imgsz,
        height=imgsz,
        segments=[SegmentItem.from_label(s) for s in labels.segments],
        crossings=[
            CrossingItem.model_validate(c.__dict__) for c in labels.crossings if c.w > 0 and c.h > 0
        ],
        mask=f"masks/{name}.png",
        meta=meta.model_dump(),
    )


def item_names(episode: int, source: SceneSource, renders: int = 1) -> list[str]:
    if renders == 1:
        return [f"g{episode:05d}-{k}" for k in range(source.states_per_garment)]
    return [
        f"g{episode:05d}-{k}-{r}" for k in range(source.states_per_garment) for r in range(renders)
    ]


def _episode_seed(seed: int, episode: int) -> int:
    return int(np.random.SeedSequence([seed, episode]).generate_state(1)[0])


def write_episode(
    out: Path, episode: int, config: WriterConfig, source: SceneSource, count: int
) -> int:
    """Write the first ``count`` images of ``episode``; returns how many were written."""
    seed = _episode_seed(config.seed, episode)
    rng = np.random.default_rng(seed)
    kind = config.garments[episode % len(config.garments)]
    mesh = source.garment(kind, rng, config.edge_length_m)
    garment_id = f"g{episode:05d}"
    rest, cov_max_m2 = source.flat(mesh)
    centre = (rest[:, :2].min(axis=0) + rest[:, :2].max(axis=0)) / 2
    look = sample_appearance(mesh, rng, tuple(centre))
    camera = episode_camera(centre, rng)
    goal_mask = rasterize(camera, rest, mesh.faces, config.imgsz)[0] >= 0
    reference = GarmentReference(
        garment_id=garment_id,
        category=mesh.category,
        garment_spec=mesh.spec,
        cov_max_m2=cov_max_m2,
        cov_max_px=int(goal_mask.sum()),
        goal_mask=f"references/{garment_id}.png",
        camera=_camera_dict(camera),
    )
    atomic_write_bytes(out / reference.goal_mask, _png_bytes(goal_mask.astype(np.uint8) * 255))
    atomic_write_bytes(
        out / "references" / f"{garment_id}.json", reference.model_dump_json(indent=1).encode()
    )
    jitter = CameraJitter()
    written = 0
    names = iter(item_names(episode, source, config.renders_per_state)[:count])

    def shots():
        for state, positions, true_m2 in source.states(mesh, rng):
            for r in range(config.renders_per_state):
                if r == 0:
                    yield state, positions, true_m2, look, camera
                else:
                    yield (
                        state,
                        positions,
                        true_m2,
                        sample_appearance(mesh, rng, tuple(centre)),
                        episode_camera(centre, rng),
                    )

    for name, (state, positions, true_m2, shot_look, shot_camera) in zip(
        names, shots(), strict=False
    ):
        shot = shot_camera.jittered(rng, jitter)
        render = render_scene(mesh, positions, shot, shot_look, config.imgsz)
        labels = scene_labels(mesh, positions, render)
        goal_px = int((rasterize(shot, rest, mesh.faces, config.imgsz)[0] >= 0).sum())
        meta = SimMeta(
            garment_id=garment_id,
            category=mesh.category,
            garment_spec=mesh.spec,
            seed=seed,
            state=state,
            coverage=CoverageMeta(
                true_m2=true_m2,
                cov_max_m2=cov_max_m2,
                ncov=true_m2 / cov_max_m2,
                mask_px=labels.coverage_px,
                cov_max_px=goal_px,
            ),
            camera=_camera_dict(shot),
            look={"print": shot_look.print_kind, "table": shot_look.table.kind},
        )
        atomic_write_bytes(out / "images" / f"{name}.png", _png_bytes(render.image))
        atomic_write_bytes(
            out / "masks" / f"{name}.png", _png_bytes(labels.mask.astype(np.uint8) * 255)
        )
        # The label file goes last: its presence marks the item complete.
        doc = label_file(name, labels, config.imgsz, meta)
        atomic_write_bytes(out / "labels" / f"{name}.json", doc.model_dump_json(indent=1).encode())
        written += 1
    return written


def _plan(config: WriterConfig, source: SceneSource) -> list[tuple[int, int]]:
    """(episode, images) covering ``n_images``; the last episode may be short."""
    per = source.states_per_garment * config.renders_per_state
    n_episodes = -(-config.n_images // per)
    return [(e, min(per, config.n_images - e * per)) for e in range(n_episodes)]


def _item_complete(out: Path, name: str) -> bool:
    """An item is complete when its label file reads and its image exists."""
    try:
        doc = ImageLabels.model_validate_json((out / "labels" / f"{name}.json").read_bytes())
    except (FileNotFoundError, ValidationError):
        return False
    return (out / doc.image).exists()


def _complete(out: Path, episode: int, count: int, source: SceneSource, renders: int = 1) -> bool:
    return all(_item_complete(out, n) for n in item_names(episode, source, renders)[:count])


def _check_resume(out: Path, config: WriterConfig) -> None:
    """Refuse to add to a folder that was written with other settings."""
    path = out / "sis-sim.json"
    if not path.exists():
        return
    try:
        before = WriterConfig.model_validate_json(path.read_bytes())
    except ValidationError as exc:
        raise ValueError(
            f"{path} is not a sis-sim writer config: {describe_validation_error(exc)}"
        ) from exc
    keep = set(WriterConfig.model_fields) - WriterConfig.RESUMABLE_CHANGES
    changed = {k for k in keep if getattr(before, k) != getattr(config, k)}
    if changed:
        detail = ", ".join(
            f"{k}: {getattr(before, k)!r} then, {getattr(config, k)!r} now" for k in sorted(changed)
        )
        raise ValueError(f"{out} was written with other settings ({detail}); use another folder")


def _worker(job: tuple[Path, int, int, WriterConfig, SceneSource]) -> int:
    out, episode, count, config, source = job
    return write_episode(out, episode, config, source, count)


def write_dataset(out: Path, config: WriterConfig, source: SceneSource) -> DatasetInfo:
    """Write (or resume) a dataset of ``config.n_images`` images into ``out``."""
    out = Path(out)
    _check_resume(out, config)
    for sub in ("images", "labels", "masks", "references"):
        (out / sub).mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / "sis-sim.json", config.model_dump_json(indent=1).encode())
    plan = _plan(config, source)
    todo = [(e, c) for e, c in plan if not _complete(out, e, c, source, config.renders_per_state)]
    done = config.n_images - sum(c for _, c in todo)
    jobs = [(out, e, c, config, source) for e, c in todo]
    with tqdm(total=config.n_images, initial=done, desc="sis-sim dataset", unit="img") as bar:
        if config.workers == 1 or len(jobs) <= 1:
            for job in jobs:
                bar.update(_worker(job))
        else:
            # spawn: each worker makes its own OpenGL context, none inherited half-made.
            ctx = multiprocessing.get_context("spawn")
            with ctx.Pool(config.workers) as pool:
                for n in pool.imap_unordered(_worker, jobs):
                    bar.update(n)
    # Count what the folder holds: a rerun with a smaller --n keeps the items beyond it.
    n_written = sum(1 for p in (out / "labels").glob("*.json") if _item_complete(out, p.stem))
    manifest = DatasetInfo(name=config.name, created_by="sis-sim", images=n_written)
    atomic_write_bytes(out / "dataset.json", manifest.model_dump_json(indent=1).encode())
    return manifest


# --- checking what was written ------------------------------------------------------------
def check_dataset(root: Path) -> list[str]:
    """Problems found in a dataset folder against docs/DATASET.md (empty: none)."""
    root = Path(root)
    problems: list[str] = []
    try:
        manifest = DatasetInfo.model_validate_json((root / "dataset.json").read_bytes())
    except FileNotFoundError:
        return [f"{root / 'dataset.json'}: missing"]
    except ValidationError as exc:
        return [f"dataset.json: {describe_validation_error(exc)}"]
    labels = sorted((root / "labels").glob("*.json"))
    if len(labels) != manifest.images:
        problems.append(f"dataset.json says {manifest.images} images, labels/ has {len(labels)}")
    for path in labels:
        try:
            doc = read_labels(path)
        except DatasetError as exc:
            problems.append(f"{path.name}: {exc.detail}")
            continue
        image = root / doc.image
        if not image.exists():
            problems.append(f"{path.name}: image {doc.image} missing")
            continue
        with Image.open(image) as im:
            if im.size != (doc.width, doc.height):
                problems.append(
                    f"{path.name}: image is {im.size}, label says {(doc.width, doc.height)}"
                )
        if doc.mask is not None and not (root / doc.mask).exists():
            problems.append(f"{path.name}: mask {doc.mask} missing")
        for s in doc.segments:
            if not all(
                0 <= v < d
                for v, d in (
                    (s.x1, doc.width),
                    (s.x2, doc.width),
                    (s.y1, doc.height),
                    (s.y2, doc.height),
                )
            ):
                problems.append(f"{path.name}: segment outside the image: {s}")
        try:
            SimMeta.model_validate(doc.meta)
        except ValidationError as exc:
            problems.append(f"{path.name}: meta: {describe_validation_error(exc)}")
    return problems

"""Training a dense SFEM model (``dense.py``): the SLE+SCD1 network or SCD2, resumable.

A ``Trainer`` holds one run's state: the model, the optimizer and its learning-rate
schedule (a linear warm-up, then a cosine down to 2 %), the epochs' log and the best
validation score. Its samples and targets are ``dense_targets.py``'s, its validation
``dense_validation.py``'s, its export ``export.py``'s.

- **Device**: the CPU or CUDA (``device.py``), mixed precision on CUDA; the files written
  are the same either way, and the card records the device and the training speed.
- **Every epoch**: the validation loss and the metrics the card reports, ``last.pt`` with
  everything ``--resume`` needs, and, when the validation score improves, the servable
  folder: ``checkpoint.pt``, ``model.onnx`` checked against torch, ``card.json``. An
  interrupted run (Ctrl-C, a crash, a time budget) leaves the best folder so far behind
  and resumes from ``last.pt``.
- **At the end**: the decoding thresholds of the best weights, chosen on the validation
  garments, go into the card.
"""

from __future__ import annotations

import json
import math
import time
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from service.sfem.cards import DENSE_CHECKPOINT_VERSION, DenseModelCard, file_sha256
from service.sfem.data import Sample, read_samples
from service.sfem.dense import DenseSeamNet, dense_loss, parameter_count
from service.sfem.dense_config import DenseTrainConfig
from service.sfem.dense_targets import (
    DenseDataset,
    crossing_box_side,
    epoch_draws,
    garment_of,
    split_by_garment,
)
from service.sfem.dense_validation import EpochLog, tune_thresholds, validate
from service.sfem.device import Precision, device_name, resolve_device
from service.sfem.export import cpu_state, export_folder, save_torch
from service.sfem.vocabulary import CROSSING_TYPES, SEAM_TYPES
from sis_contract.files import atomic_write_text

# Kept from the run before a --resume: a different value is a different network or input.
RESUME_FIXED = ("task", "imgsz", "base_channels", "stride", "garment")


def cosine_with_warmup(warmup: int, total: int) -> Callable[[int], float]:
    """The learning-rate factor of step ``step``: linear from 1/warmup to 1 over ``warmup``
    steps, then a cosine from 1 down to 0.02 at ``total``."""

    def factor(step: int) -> float:
        if step < warmup:
            return (step + 1) / warmup
        progress = min(1.0, (step - warmup) / max(1, total - warmup))
        return 0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * progress))

    return factor


def load_initial_weights(model: DenseSeamNet, folder: Path, config: DenseTrainConfig) -> dict:
    """Load a trained model folder's ``checkpoint.pt`` into ``model`` (``--init``).

    The network must be the same (task, width, stride, heads), with one exception: an SCD2
    run may start from an SLE+SCD1 folder of the same width and stride. The seam-map is
    the camera image with the seam lines drawn on it, so the encoder–decoder and the
    crossing head of SCD1 are a start that already finds crossings; its seam and garment
    heads, which SCD2 has not, are left out. Returns what the card records of the starting
    model: its folder, checkpoint hash, how it was trained and which weights it gave.
    """
    card_path = folder / "card.json"
    if not card_path.exists():
        raise FileNotFoundError(f"--init: {card_path} not found: give a trained model folder")
    base = DenseModelCard.load(folder)
    transfer = config.task == "scd2" and base.task == "sle+scd1"
    if base.task != config.task and not transfer:
        raise ValueError(f"--init: {folder} is a {base.task} model, this run trains {config.task}")
    shared = ("base_channels", "stride", "head_channels", "in_channels", "crossing_types")
    theirs, ours = base.config.model_dump(), config.dense_config.model_dump()
    mismatch = (
        any(theirs[k] != ours[k] for k in shared)
        if transfer
        else base.config != config.dense_config
    )
    if mismatch:
        raise ValueError(
            f"--init: {folder}'s network {base.config.model_dump()} differs from this run's "
            f"{config.dense_config.model_dump()} (match --base-channels and the heads)"
        )
    checkpoint = folder / base.checkpoint_file
    state = torch.load(checkpoint, map_location="cpu", weights_only=True)
    if state.get("version") != DENSE_CHECKPOINT_VERSION:
        raise ValueError(
            f"--init: {checkpoint} is not a version {DENSE_CHECKPOINT_VERSION} checkpoint"
        )
    weights = state["model"]
    if transfer:
        own = model.state_dict()
        weights = {k: v for k, v in weights.items() if k in own}
        missing = sorted(set(own) - set(weights))
        if missing:
            raise ValueError(f"--init: {folder} lacks {missing[:3]} of this run's network")
        left_out = sorted({k.split(".")[0] for k in state["model"] if k not in own})
        print(f"--init: SCD2 from the SLE+SCD1 {folder}, without its {', '.join(left_out)}")
    model.load_state_dict(weights)
    print(f"--init: starting from {folder} (best epoch {base.best_epoch} of its run)")
    return {
        "folder": str(folder),
        "checkpoint_sha256": file_sha256(checkpoint),
        "dataset": base.dataset,
        "data_command": base.data_command,
        "train_command": base.train_command,
        "train_images": base.train_images,
        "epochs": base.epochs,
        "train_seconds": base.train_seconds,
        "best_val_score": base.best_val_score,
        "init_from": base.init_from,
        "task": base.task,
        "weights": "encoder-decoder and crossing head" if transfer else "all",
    }


class Trainer:
    """One training run into ``config.out``: its data, model, optimizer, schedule and log."""

    def __init__(self, config: DenseTrainConfig, resume: bool = False):
        for name, size in (("imgsz", config.imgsz), ("crop", config.crop)):
            if size % 32:
                raise ValueError(f"{name} must be a multiple of 32, got {size}")
        self.config = config
        self.device = resolve_device(config.device)
        self.precision = Precision.of(self.device)
        torch.manual_seed(config.seed)
        torch.set_num_threads(config.threads)
        self.out = Path(config.out)
        self.out.mkdir(parents=True, exist_ok=True)
        samples = self._read_samples()
        self.train_samples, self.val_samples = split_by_garment(samples, config.val_fraction)
        self.folder_of = [self._folder_index[id(s)] for s in self.train_samples]
        if config.weights is not None:
            empty = [config.data[f] for f in range(len(config.data)) if f not in self.folder_of]
            if empty:
                raise ValueError(
                    f"{empty[0]} has no training images left once the validation garments are "
                    "held out: give it more images or lower --val-fraction"
                )
        self.draws = config.samples_per_epoch or len(self.train_samples)
        self.model = DenseSeamNet(config.dense_config).to(self.device)
        self.optimizer = torch.optim.AdamW(
            self.model.parameters(), lr=config.lr, weight_decay=config.weight_decay
        )
        self.scaler = self.precision.scaler()
        total_steps = math.ceil(self.draws / config.batch) * config.epochs
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer, cosine_with_warmup(min(200, total_steps // 10 + 1), total_steps)
        )
        self.start_epoch = 0
        self.log: list[EpochLog] = []
        self.train_seconds = 0.0
        self.best: float | None = None
        self.last = self.out / "last.pt"
        self.init_from = self._resume() if resume else None
        if config.init is not None and self.start_epoch == 0:
            self.init_from = load_initial_weights(self.model, Path(config.init), config)
        self.card = self._new_card(samples)
        self.train_set = DenseDataset(self.train_samples, config, train=True)
        self.val_set = DenseDataset(self.val_samples, config, train=False)
        print(
            f"dense {config.task}: {parameter_count(self.model) / 1e6:.2f} M parameters, "
            f"{len(self.train_samples)} training and {len(self.val_samples)} validation images "
            f"({len({garment_of(s) for s in self.val_samples})} held-out garments), "
            f"{config.crop}² crops, serving at {config.imgsz}²; {self.draws} draws an epoch on "
            f"{device_name(self.device)}, {self.precision.name}"
        )

    def _read_samples(self) -> list[Sample]:
        """Every data folder's samples; ``_folder_index`` maps each to its folder."""
        samples: list[Sample] = []
        self._folder_index: dict[int, int] = {}  # id(sample) -> its data folder
        for f, folder in enumerate(self.config.data):
            read = read_samples(Path(folder))
            self._folder_index.update((id(s), f) for s in read)
            samples += read
        if self.config.dense_config.garment:
            unmasked = [s.name for s in samples if s.mask_path is None]
            if unmasked:
                raise ValueError(
                    f"the garment head needs the garment masks (DATASET.md masks/), but "
                    f"{len(unmasked)} image(s) have none (first: {unmasked[0]}): use a dataset "
                    "with masks or --no-garment"
                )
        return samples

    def _resume(self) -> dict | None:
        """Load ``last.pt`` when there is one; returns the run's ``init_from``."""
        if not self.last.exists():
            print(f"--resume: no {self.last} yet, starting afresh")
            return None
        state = torch.load(self.last, map_location="cpu", weights_only=False)
        if state.get("version") != DENSE_CHECKPOINT_VERSION:
            raise ValueError(
                f"{self.last} is not a version {DENSE_CHECKPOINT_VERSION} dense checkpoint"
            )
        before = DenseTrainConfig.model_validate(state["config"]).model_dump()
        now = self.config.model_dump()
        for key in RESUME_FIXED:
            if before[key] != now[key]:
                raise ValueError(f"--resume: {key} was {before[key]!r}, now {now[key]!r}")
        self.model.load_state_dict(state["model"])
        self.optimizer.load_state_dict(state["optimizer"])  # onto the parameters' device
        self.scheduler.load_state_dict(state["scheduler"])
        self.start_epoch = state["epoch"] + 1
        self.log = [EpochLog.model_validate(e) for e in state["log"]]
        self.train_seconds = state["train_seconds"]
        self.best = state["best"]
        return state.get("init_from")

    def _new_card(self, samples: list[Sample]) -> DenseModelCard:
        config = self.config
        scale = config.imgsz / max(max(s.width, s.height) for s in samples)
        card = DenseModelCard(
            task=config.task,
            seam_types=list(SEAM_TYPES) if config.task == "sle+scd1" else [],
            crossing_types=list(CROSSING_TYPES),
            config=config.dense_config,
            imgsz=config.imgsz,
            lambda_thres=config.lambda_input,
            min_segment_px=config.lambda_input,
            crossing_box_px=crossing_box_side(samples, scale),
            seam_map_source=(
                None if config.task != "scd2" else (config.seam_map_dir or "ground_truth")
            ),
            dataset=", ".join(config.data),
            data_command=config.data_command,
            train_command=config.train_command,
            seed=config.seed,
            train_images=len(self.train_samples),
            val_images=len(self.val_samples),
            threads=config.threads,
            init_from=self.init_from,
        )
        card.metrics["device"] = device_name(self.device)
        card.metrics["precision"] = self.precision.name
        if config.weights is not None:
            card.metrics["data_weights"] = dict(zip(config.data, config.weights, strict=True))
        return card

    def save_last(self, epoch: int) -> None:
        save_torch(
            {
                "version": DENSE_CHECKPOINT_VERSION,
                "config": self.config.model_dump(),
                "model": cpu_state(self.model),
                "optimizer": self.optimizer.state_dict(),
                "scheduler": self.scheduler.state_dict(),
                "epoch": epoch,
                "log": [e.model_dump() for e in self.log],
                "train_seconds": self.train_seconds,
                "best": self.best,
                "init_from": self.init_from,
            },
            self.last,
        )

    def write_log(self) -> None:
        atomic_write_text(
            self.out / "train_log.json", json.dumps([e.model_dump() for e in self.log], indent=1)
        )

    def loader(self, epoch: int) -> DataLoader:
        """The epoch's training batches: shuffled, or the weighted draws of ``epoch_draws``."""
        config = self.config
        self.train_set.set_epoch(epoch)
        generator = torch.Generator().manual_seed(config.seed * 1000 + epoch)
        order: dict[str, Any] = (
            {"shuffle": True, "generator": generator}
            if config.weights is None and config.samples_per_epoch is None
            else {
                "sampler": epoch_draws(
                    self.folder_of,
                    config.weights or [1.0] * len(config.data),
                    self.draws,
                    np.random.default_rng((config.seed, epoch, 1)),
                )
            }
        )
        return DataLoader(
            self.train_set,
            batch_size=config.batch,
            num_workers=1,
            persistent_workers=False,
            pin_memory=self.device.type == "cuda",
            drop_last=self.draws > config.batch,
            **order,
        )

    def train_epoch(self, epoch: int) -> EpochLog:
        """One epoch's steps and its validation."""
        config, model = self.config, self.model
        started = time.perf_counter()
        model.train()
        loader = self.loader(epoch)
        running, n, seen = 0.0, 0, 0
        bar = tqdm(loader, desc=f"epoch {epoch + 1}/{config.epochs}", unit="batch", leave=False)
        for images, targets in bar:
            images = images.to(self.device, non_blocking=True)
            targets = {k: v.to(self.device, non_blocking=True) for k, v in targets.items()}
            with self.precision.autocast():
                outputs = model(images)
            # The loss in float32: the focal loss's logs of small probabilities.
            loss, _ = dense_loss(tuple(o.float() for o in outputs), targets)
            self.optimizer.zero_grad(set_to_none=True)
            self.scaler.scale(loss).backward()
            self.scaler.unscale_(self.optimizer)
            torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
            self.scaler.step(self.optimizer)
            self.scaler.update()
            self.scheduler.step()
            running += float(loss.detach())
            n += 1
            seen += len(images)
            bar.set_postfix(loss=f"{running / n:.3f}")
        train_time = time.perf_counter() - started
        metrics = validate(model, self.val_set, config, self.card)
        seconds = time.perf_counter() - started
        self.train_seconds += seconds
        return EpochLog(
            epoch=epoch + 1,
            train_loss=running / max(n, 1),
            seconds=seconds,
            images_per_second=seen / train_time if train_time > 0 else None,
            **metrics,
        )

    def record(self, epoch: int, entry: EpochLog) -> bool:
        """Log the epoch, export the folder when its score is the best so far, save
        ``last.pt``; returns whether it was the best."""
        self.log.append(entry)
        improved = self.best is None or entry.score > self.best
        if improved:
            self.best = entry.score
            card = self.card
            card.epochs = epoch + 1
            card.best_epoch = epoch + 1
            card.best_val_score = entry.score
            card.train_seconds = self.train_seconds
            card.metrics["validation"] = entry.model_dump()
            export_folder(self.model, self.out, card)
        self.save_last(epoch)
        self.write_log()
        return improved

    def run(self) -> DenseModelCard:
        """The epochs from ``start_epoch`` (or to the time budget); returns the best
        folder's card, its decoding thresholds chosen on the validation garments."""
        config = self.config
        try:
            for epoch in range(self.start_epoch, config.epochs):
                if config.max_minutes is not None and self.train_seconds >= config.max_minutes * 60:
                    print(f"time budget of {config.max_minutes} min reached after {epoch} epochs")
                    break
                entry = self.train_epoch(epoch)
                improved = self.record(epoch, entry)
                print_epoch(entry, improved)
        except KeyboardInterrupt:
            print("interrupted: the best model so far is in", self.out)
            raise
        finally:
            if self.log:
                self._record_curve()
        final = DenseModelCard.load(self.out)
        if self.log:
            best_model = DenseSeamNet(final.config)
            best_model.load_state_dict(
                torch.load(self.out / final.checkpoint_file, map_location="cpu", weights_only=True)[
                    "model"
                ]
            )
            final.metrics["threshold_sweep"] = tune_thresholds(
                best_model, final, self.val_samples, config
            )
            final.save(self.out)
        last_entry = self.log[-1] if self.log else None
        if last_entry is not None and last_entry.predictions == 0:
            warnings.warn(
                f"the trained model predicts nothing on "
                f"{min(len(self.val_samples), config.val_metric_images)} validation images: "
                "train longer or on more data before serving it",
                stacklevel=3,
            )
        return final

    def _record_curve(self) -> None:
        """The card of the folder as it stands, with the whole curve for the record."""
        try:
            saved = DenseModelCard.load(self.out)
            saved.metrics["curve"] = [e.model_dump() for e in self.log]
            saved.metrics["epochs_run"] = len(self.log)
            saved.metrics["train_seconds_total"] = self.train_seconds
            saved.save(self.out)
        except (FileNotFoundError, ValueError):
            pass


def print_epoch(entry: EpochLog, improved: bool) -> None:
    iou = "-" if entry.seam_line_iou is None else f"{entry.seam_line_iou:.3f}"
    p = "-" if entry.crossing_precision is None else f"{entry.crossing_precision:.2f}"
    r = "-" if entry.crossing_recall is None else f"{entry.crossing_recall:.2f}"
    print(
        f"epoch {entry.epoch}: train {entry.train_loss:.3f}, val {entry.val_loss:.3f}, "
        f"line IoU {iou}, crossings P {p} R {r}, {entry.predictions} predictions, "
        f"{entry.seconds:.0f} s, {entry.images_per_second or 0:.1f} training images/s"
        f"{' (best, exported)' if improved else ''}",
        flush=True,
    )


def train_dense(config: DenseTrainConfig, resume: bool = False) -> DenseModelCard:
    """Train (or resume) a dense model into ``config.out``; returns the best folder's card."""
    return Trainer(config, resume).run()

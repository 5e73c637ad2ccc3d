"""``sis train-sfem``, ``sis export``, ``sis quantize`` and ``sis evaluate-sfem``: the shipped detectors' commands.

- ``sis train-sfem sle+scd1|scd2`` trains a dense SFEM model (``service/sfem/dense.py``):
  the shared SLE + SCD1 network on images, or SCD2 on seam-maps. Every epoch leaves a
  servable folder (best so far) and ``last.pt`` for ``--resume``; Ctrl-C keeps both.
- ``sis export FOLDER`` writes the served files of a training folder from the best
  weights (or ``--weights last``), with the decoding thresholds chosen on the validation
  garments, ONNX checked against torch and the files' sha256 in the card.
- ``sis quantize FOLDER --calib DATA`` writes the folder's 8-bit ONNX network, calibrated
  on images of the training kind (``service/sfem/quantize.py``), served by default.
- ``sis evaluate-sfem`` runs the pipeline as served over a dataset and prints the paper's
  metrics beside the outline baseline.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    t = subparsers.add_parser(
        "train-sfem",
        help="train a dense SFEM model: the shared SLE+SCD1 network, or SCD2",
    )
    t.add_argument("task", choices=("sle+scd1", "scd2"), help="which network")
    t.add_argument("--data", type=Path, nargs="+", required=True, help="DATASET.md folder(s)")
    t.add_argument(
        "--weights",
        type=float,
        nargs="+",
        default=None,
        help="share of the draws from each --data folder, one per folder (e.g. a lab's photos "
        "4, simulated scenes 1); default: every image once an epoch",
    )
    t.add_argument(
        "--samples-per-epoch",
        type=int,
        default=None,
        help="training draws an epoch (default: the training images)",
    )
    t.add_argument(
        "--device",
        default="auto",
        help="auto (CUDA when torch finds a GPU), cpu, cuda or cuda:N; mixed precision on CUDA",
    )
    t.add_argument("--out", type=Path, required=True, help="model folder to write")
    t.add_argument(
        "--imgsz",
        type=int,
        default=None,
        help="served input size (default: 512; scd2: 256, the shipped models' sizes)",
    )
    t.add_argument(
        "--crop", type=int, default=None, help="training window (default: 384; scd2: the --imgsz)"
    )
    t.add_argument("--epochs", type=int, default=30, help="epochs of the learning-rate schedule")
    t.add_argument("--batch", type=int, default=8, help="images per step")
    t.add_argument("--lr", type=float, default=2e-3, help="peak learning rate (AdamW)")
    t.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    t.add_argument("--base-channels", type=int, default=16, help="network width at stride 2")
    t.add_argument("--max-minutes", type=float, default=None, help="stop after this training time")
    t.add_argument("--seed", type=int, default=0, help="random seed")
    t.add_argument("--val-fraction", type=float, default=0.1, help="share of garments held out")
    t.add_argument(
        "--seam-maps",
        type=Path,
        default=None,
        help="SCD2: folder of SLE seam-maps (default: drawn from the labels)",
    )
    t.add_argument(
        "--sle",
        type=Path,
        default=None,
        help="SCD2: draw the training seam-maps with this trained SLE (into OUT/seam_maps), "
        "as the paper does",
    )
    t.add_argument(
        "--data-command", default="", help="the command that made the data (for the card)"
    )
    t.add_argument(
        "--no-garment",
        action="store_true",
        help="sle+scd1 without the garment head (for datasets without masks/)",
    )
    t.add_argument(
        "--init",
        type=Path,
        default=None,
        help="fine-tune: start from this trained model folder's weights (same network), "
        "with a new learning-rate schedule",
    )
    t.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    t.set_defaults(handler=run_train)

    e = subparsers.add_parser(
        "export",
        help="write a training folder's served files from its weights",
    )
    e.add_argument("folder", type=Path, help="a train-sfem output folder (holds last.pt)")
    e.add_argument(
        "--weights",
        choices=("best", "last"),
        default="best",
        help="the best epoch's weights (already served) or the newest epoch's",
    )
    e.add_argument(
        "--out", type=Path, default=None, help="served folder to write (default: FOLDER)"
    )
    e.set_defaults(handler=run_export)

    q = subparsers.add_parser(
        "quantize",
        help="write a served dense folder's 8-bit ONNX network, calibrated on a dataset",
    )
    q.add_argument("folder", type=Path, help="a served dense model folder (holds model.onnx)")
    q.add_argument(
        "--calib", type=Path, required=True, help="DATASET.md folder of the training kind"
    )
    q.add_argument("--n", type=int, default=40, help="calibration images (the first N)")
    q.add_argument(
        "--sle",
        type=Path,
        default=None,
        help="SCD2: the SLE that draws the calibration seam-maps (default: the shipped one)",
    )
    q.add_argument(
        "--data-command", default="", help="the command that made the data (for the card)"
    )
    q.add_argument(
        "--scheme",
        choices=["s8-reduced", "u8", "s8"],
        default="s8-reduced",
        help="weights: 7-bit int8 or uint8 give the same answers on every x86 CPU; full-range "
        "int8 saturates on AVX2 CPUs without VNNI",
    )
    q.set_defaults(handler=run_quantize)

    v = subparsers.add_parser(
        "evaluate-sfem",
        help="the served SFEM on a dataset: seam-line IoU, crossings P/R, mAP@0.5, outline baseline",
    )
    v.add_argument("--data", type=Path, required=True, help="DATASET.md folder")
    v.add_argument(
        "--sle", type=Path, default=None, help="SLE model folder (default: the shipped one)"
    )
    v.add_argument("--scd1", type=Path, default=None, help="SCD1 model folder (default: the SLE's)")
    v.add_argument(
        "--scd2", type=Path, default=None, help="SCD2 model folder (default: the shipped one)"
    )
    v.add_argument("--limit", type=int, default=None, help="first N images only")
    v.add_argument("--out", type=Path, default=None, help="write the report here (JSON)")
    v.add_argument(
        "--record",
        action="store_true",
        help="also record the figures in the model cards (metrics.evaluation.DATASET)",
    )
    v.set_defaults(handler=run_evaluate)


def fail(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


def run_train(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from service.sfem.dense_config import DenseTrainConfig
    from service.sfem.dense_train import train_dense

    scd2 = args.task == "scd2"
    imgsz = args.imgsz or (256 if scd2 else 512)
    if args.sle is not None:
        if not scd2:
            return fail("--sle only applies to scd2")
        from service.sfem.data import read_samples, write_sle_seam_maps

        samples = [s for d in args.data for s in read_samples(d)]
        if len({s.name for s in samples}) != len(samples):
            return fail("--sle needs image names unique across the --data folders")
        try:
            args.seam_maps = write_sle_seam_maps(args.sle, samples, args.out / "seam_maps")
        except (ValueError, FileNotFoundError) as exc:
            return fail(str(exc))
    try:
        config = DenseTrainConfig(
            task=args.task,
            data=[str(d) for d in args.data],
            weights=args.weights,
            samples_per_epoch=args.samples_per_epoch,
            device=args.device,
            out=str(args.out),
            imgsz=imgsz,
            crop=args.crop or (imgsz if scd2 else 384),
            batch=args.batch,
            epochs=args.epochs,
            lr=args.lr,
            threads=args.threads,
            base_channels=args.base_channels,
            max_minutes=args.max_minutes,
            seed=args.seed,
            val_fraction=args.val_fraction,
            seam_map_dir=str(args.seam_maps) if args.seam_maps else None,
            garment=not args.no_garment,
            init=str(args.init) if args.init else None,
            data_command=args.data_command,
            train_command="sis " + " ".join(shlex.quote(a) for a in sys.argv[1:]),
        )
    except ValidationError as exc:
        error = exc.errors()[0]
        where = f"{error['loc'][0]}: " if error["loc"] else ""
        return fail(f"invalid option: {where}{error['msg']}")
    try:
        card = train_dense(config, resume=args.resume)
    except KeyboardInterrupt:
        print(f"stopped; resume with the same command and --resume ({args.out}/last.pt)")
        return 130
    except (ValueError, FileNotFoundError, RuntimeError) as exc:
        return fail(str(exc))
    val = card.metrics.get("validation", {})
    print(
        f"{card.task}: best epoch {card.best_epoch} of {card.metrics.get('epochs_run')}, "
        f"validation score {card.best_val_score:.3f} (line IoU {val.get('seam_line_iou')}, "
        f"crossings P {val.get('crossing_precision')} R {val.get('crossing_recall')}); "
        f"ONNX checked (max |Δ| {card.onnx_max_abs_diff:.2g}); served folder {args.out}"
    )
    sle = f" --sle {shlex.quote(str(args.sle))}" if card.task == "scd2" and args.sle else ""
    print(
        f"served in float; for the 8-bit network the service runs by default: sis quantize "
        f"{shlex.quote(str(args.out))} --calib DATASET{sle} (images of the training kind)"
    )
    return 0


def run_export(args: argparse.Namespace) -> int:
    import torch

    from service.sfem.data import read_samples
    from service.sfem.dense import DENSE_CHECKPOINT_VERSION, DenseModelCard, DenseSeamNet
    from service.sfem.dense_config import DenseTrainConfig
    from service.sfem.dense_targets import split_by_garment
    from service.sfem.dense_validation import tune_thresholds
    from service.sfem.export import export_folder

    last = args.folder / "last.pt"
    if not last.is_file():
        return fail(f"{last} not found: export needs a train-sfem folder")
    try:
        state = torch.load(last, map_location="cpu", weights_only=False)
        if state.get("version") != DENSE_CHECKPOINT_VERSION:
            return fail(f"{last} is not a version {DENSE_CHECKPOINT_VERSION} dense checkpoint")
        config = DenseTrainConfig.model_validate(state["config"])
        card = DenseModelCard.load(args.folder)
    except (FileNotFoundError, ValueError) as exc:
        return fail(f"{args.folder}: {exc} (train at least one epoch first)")
    except Exception as exc:  # a truncated or foreign checkpoint
        return fail(f"cannot read {last}: {exc}")
    model = DenseSeamNet(config.dense_config)
    if args.weights == "last":
        model.load_state_dict(state["model"])
        card.metrics["exported_from"] = f"last.pt after epoch {state['epoch'] + 1}"
    else:
        best = torch.load(args.folder / card.checkpoint_file, map_location="cpu", weights_only=True)
        model.load_state_dict(best["model"])
        card.metrics["exported_from"] = f"the best epoch ({card.best_epoch})"
    card.metrics["curve"] = state["log"]
    samples = [s for folder in config.data for s in read_samples(Path(folder))]
    _, val_samples = split_by_garment(samples, config.val_fraction)
    card.metrics["threshold_sweep"] = tune_thresholds(model, card, val_samples, config)
    out = args.out or args.folder
    export_folder(model, out, card)
    print(
        f"exported {card.metrics['exported_from']} to {out}: seam threshold "
        f"{card.seam_threshold}, crossing threshold {card.crossing_threshold} (chosen on "
        f"{min(len(val_samples), config.val_metric_images)} validation images), ONNX max "
        f"|Δ| {card.onnx_max_abs_diff:.2g}"
    )
    return 0


def run_quantize(args: argparse.Namespace) -> int:
    import numpy as np
    from PIL import Image

    from service.settings import Settings
    from service.sfem.cards import DenseModelCard, is_dense_folder
    from service.sfem.dataset import load_dataset
    from service.sfem.dense_infer import DenseDetector
    from service.sfem.quantize import QuantizationError, quantize_folder
    from service.sfem.runtime import ModelLoadError

    if args.n < 1:
        return fail(f"--n must be at least 1, got {args.n}")
    if not is_dense_folder(args.folder):
        return fail(f"{args.folder} is not a dense model folder (no dense card.json)")
    try:
        items = list(load_dataset(args.calib))[: args.n]
    except (FileNotFoundError, ValueError) as exc:
        return fail(f"--calib {args.calib}: {exc}")
    if not items:
        return fail(f"--calib {args.calib} has no images")
    images = []
    for item in items:
        try:
            with Image.open(item.image_path) as im:
                images.append(np.asarray(im.convert("RGB")))
        except OSError as exc:  # missing, truncated or not an image
            return fail(f"cannot read calibration image {item.image_path}: {exc}")
    sle = None
    try:
        if DenseModelCard.load(args.folder).task == "scd2":
            settings = Settings()
            sle_path = args.sle or settings.model_path(settings.sle_model)
            if sle_path is None:
                return fail("an SCD2 folder is calibrated on seam-maps: give --sle")
            sle = DenseDetector(sle_path, backend="onnx", precision="float")
        card = quantize_folder(
            args.folder, images, str(args.calib), args.data_command, sle, scheme=args.scheme
        )
    except (ModelLoadError, QuantizationError, ValueError) as exc:
        return fail(str(exc))
    info = card.int8 or {}
    print(
        f"wrote {args.folder / str(card.int8_file)} ({len(images)} calibration images): "
        f"|Δ probability| at most {info.get('max_abs_prob_diff', float('nan')):.3g}, "
        f"99.9th percentile {info.get('p999_abs_prob_diff', float('nan')):.3g}, seam-line "
        f"IoU against the float network {show(info.get('agreement_iou'))}"
    )
    return 0


def show(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.3f}"


PAPER_FIGURES = {  # Sec. V-A, real photographs
    "seam_line_iou": 0.734,
    "crossing_precision": 0.915,
    "crossing_recall": 0.878,
}


def record_in_card(folder: Path, report, precision: str = "float") -> None:
    """The report's headline figures into ``folder``'s card, beside the paper's."""
    from service.sfem.dense import DenseModelCard, is_dense_folder

    if not is_dense_folder(folder):
        return
    card = DenseModelCard.load(folder)
    figures = report.model_dump(
        include={
            "dataset",
            "categories",
            "images",
            "seam_line_iou",
            "outline_baseline_iou",
            "crossing_precision",
            "crossing_recall",
            "scd1_precision",
            "scd1_recall",
            "map50",
            "garment_iou",
            "scd2_precision",
            "scd2_recall",
            "scd2_per_image",
            "measured_on",
        },
        mode="json",
    )
    figures["crossing_by_type"] = [c.model_dump() for c in report.crossing_by_type]
    figures["scd1_by_type"] = [c.model_dump() for c in report.scd1_by_type]
    figures["scd2_by_type"] = [c.model_dump() for c in report.scd2_by_type]
    figures["seam_by_type"] = [c.model_dump() for c in report.seam_by_type]
    figures["paper_real"] = PAPER_FIGURES
    figures["precision"] = precision
    card.metrics.setdefault("evaluation", {})[Path(report.dataset).name] = figures
    card.save(folder)


def run_evaluate(args: argparse.Namespace) -> int:
    from service.settings import Settings
    from service.sfem.dense_eval import evaluate_pipeline
    from service.sfem.loading import load_detector
    from service.sfem.pipeline import SeamPipeline
    from service.sfem.runtime import ModelLoadError

    settings = Settings()
    try:
        sle_path = args.sle or settings.model_path(settings.sle_model)
        scd2_path = args.scd2 or settings.model_path(settings.scd2_model)
        if sle_path is None or scd2_path is None:
            return fail("no SLE or SCD2 model: give --sle and --scd2")

        def load(path: Path):
            return load_detector(
                path, threads=settings.onnx_threads, precision=settings.sfem_precision
            )

        sle = load(sle_path)
        scd1 = load(args.scd1) if args.scd1 else sle
        pipeline = SeamPipeline(sle=sle, scd1=scd1, scd2=load(scd2_path))
        report = evaluate_pipeline(pipeline, args.data, limit=args.limit)
    except (ValueError, FileNotFoundError, ModelLoadError) as exc:
        return fail(str(exc))
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(report.model_dump_json(indent=2) + "\n")
    if args.record:
        for folder in {Path(d.folder).resolve() for d in pipeline.models.values() if d}:
            record_in_card(folder, report, settings.sfem_precision)
    served = ", ".join(
        f"{name} {d.served['file']}" for name, d in pipeline.models.items() if d is not None
    )
    print(f"{report.images} images of {report.dataset} ({', '.join(report.categories)})")
    print(f"served: {served} (SIS_SFEM_PRECISION={settings.sfem_precision})")
    print(
        f"seam-line IoU ({report.line_thickness_px:g} px lines): {show(report.seam_line_iou)}"
        f"   outline baseline: {show(report.outline_baseline_iou)}   (paper, real: 0.734)"
    )
    print(
        f"crossings, SCD1+SCD2 merged: precision {show(report.crossing_precision)}, "
        f"recall {show(report.crossing_recall)}   (paper: 0.915 / 0.878); "
        f"SCD1 alone {show(report.scd1_precision)} / {show(report.scd1_recall)}"
    )
    print(
        f"SCD2 alone on the seam-map (the Ab-SI candidates): precision "
        f"{show(report.scd2_precision)}, recall {show(report.scd2_recall)}, "
        f"{show(report.scd2_per_image)} crossings per image"
    )
    print("  type        gt    merged P / R    SCD1 P / R      SCD2 P / R")
    for c, c1, c2 in zip(
        report.crossing_by_type,
        report.scd1_by_type or report.crossing_by_type,
        report.scd2_by_type or report.crossing_by_type,
        strict=True,
    ):
        print(
            f"  {c.type:11s} {c.ground_truth:4d}  {show(c.precision)} / {show(c.recall)}  "
            f"{show(c1.precision)} / {show(c1.recall)}  {show(c2.precision)} / {show(c2.recall)}"
        )
    print("seam-line IoU by seam type:")
    for t in report.seam_by_type:
        print(f"  {t.type:9s} {show(t.seam_line_iou)}  ({t.images} images)")
    print(f"measured on: {report.measured_on}")
    print(f"mAP@0.5 (16 oriented classes): {show(report.map50)}")
    if report.garment_iou is not None:
        print(f"garment IoU (the gate's map against the mask): {show(report.garment_iou)}")
    for ap in report.per_class:
        if ap.ground_truth or ap.predictions:
            print(
                f"  {ap.name:24s} AP@0.5 {show(ap.ap50)}  gt {ap.ground_truth}  "
                f"pred {ap.predictions}"
            )
    print(f"{report.seconds_per_image * 1000:.0f} ms per image")
    return 0

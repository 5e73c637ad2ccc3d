"""``sis train sle|scd1|scd2`` and ``sis evaluate-detector``: the detectors' command line.

Training writes a model folder (``model.onnx``, ``card.json``, ``checkpoint.pt``, plus
``last.pt`` and ``history.json`` to resume and inspect) that ``SIS_SLE_MODEL`` and the
other model settings can name. Evaluation prints the report and writes it as JSON.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    train = subparsers.add_parser("train", help="train an SFEM detector (SLE, SCD1 or SCD2)")
    tasks = train.add_subparsers(dest="task", required=True)
    for task, help in (
        ("sle", "seam line-segment extractor: 16 oriented seam classes"),
        ("scd1", "seam crossing detector on the image"),
        ("scd2", "seam crossing detector on the seam-map"),
    ):
        parser = tasks.add_parser(task, help=help)
        parser.add_argument("--data", type=Path, required=True, help="DATASET.md folder")
        parser.add_argument("--out", type=Path, required=True, help="model folder to write")
        parser.add_argument(
            "--val", type=Path, help="validation dataset (default: every 5th image)"
        )
        parser.add_argument("--imgsz", type=int, default=640, help="square input size (×32)")
        parser.add_argument("--epochs", type=int, default=100)
        parser.add_argument("--batch", type=int, default=16)
        parser.add_argument("--workers", type=int, default=2, help="DataLoader worker processes")
        parser.add_argument("--lr", type=float, default=2e-3)
        parser.add_argument("--device", default="auto", help="auto, cpu, cuda, cuda:N")
        parser.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
        parser.add_argument(
            "--lambda-thres", type=float, default=8.0, help="Algorithm 1's λ in input pixels"
        )
        parser.add_argument("--base-channels", type=int, default=16, help="network width")
        parser.add_argument("--depth", type=int, default=1, help="bottlenecks per C2f block")
        parser.add_argument("--stride", type=int, choices=(4, 8), default=8)
        parser.add_argument("--head-channels", type=int, default=64)
        parser.add_argument("--seed", type=int, default=0)
        parser.add_argument(
            "--max-minutes", type=float, default=None, help="stop after this training time"
        )
        if task == "scd2":
            parser.add_argument(
                "--sle",
                type=Path,
                help="SLE model folder drawing the seam-maps (default: ground-truth segments)",
            )
        parser.set_defaults(handler=run_train)

    evaluate = subparsers.add_parser(
        "evaluate-detector", help="seam-line IoU, crossing precision/recall and mAP@0.5"
    )
    evaluate.add_argument("--model", type=Path, required=True, help="model folder")
    evaluate.add_argument("--data", type=Path, required=True, help="DATASET.md folder")
    evaluate.add_argument("--out", type=Path, help="write the report here (JSON)")
    evaluate.add_argument("--sle", type=Path, help="SCD2: draw the seam-maps with this SLE")
    evaluate.add_argument(
        "--merge-with",
        type=Path,
        metavar="SCD2",
        help="with an SCD1 --model: evaluate its merge with this SCD2 (the paper's figures)",
    )
    evaluate.add_argument("--crossings-per-type", type=int, default=2, help="kept by the merge")
    evaluate.add_argument(
        "--crossing-distance", type=float, default=20.0, help="crossing match radius in pixels"
    )
    evaluate.add_argument("--line-thickness", type=float, default=20.0, help="seam-line IoU px")
    evaluate.set_defaults(handler=run_evaluate)


def fail(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


def run_train(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from service.sfem.train import TrainConfig, train

    try:
        config = TrainConfig(
            task=args.task,
            data=args.data,
            out=args.out,
            val=args.val,
            imgsz=args.imgsz,
            epochs=args.epochs,
            batch=args.batch,
            workers=args.workers,
            lr=args.lr,
            device=args.device,
            lambda_thres=args.lambda_thres,
            sle=getattr(args, "sle", None),
            base_channels=args.base_channels,
            depth=args.depth,
            stride=args.stride,
            head_channels=args.head_channels,
            seed=args.seed,
            max_minutes=args.max_minutes,
        )
    except ValidationError as exc:
        return fail(f"invalid option: {exc}")
    try:
        result = train(config, resume=args.resume)
    except (ValueError, FileNotFoundError, RuntimeError) as exc:
        return fail(str(exc))
    card = result.card
    print(
        f"{card.task}: {card.epochs} epochs, best validation loss {card.best_val_loss:.4f}, "
        f"ONNX checked (max |Δ| {card.onnx_max_abs_diff:.2g}); model folder {config.out}"
    )
    return 0


def show(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.3f}"


def write_report(path: Path | None, text: str) -> None:
    if path:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text + "\n")


def run_evaluate_merge(args: argparse.Namespace) -> int:
    from service.sfem.evaluate import evaluate_merged_crossings
    from service.sfem.inference import ModelLoadError

    try:
        report = evaluate_merged_crossings(
            args.model,
            args.merge_with,
            args.data,
            sle=args.sle,
            crossings_per_type=args.crossings_per_type,
            crossing_distance_px=args.crossing_distance,
        )
    except (ValueError, FileNotFoundError, ModelLoadError) as exc:
        return fail(str(exc))
    write_report(args.out, report.model_dump_json(indent=2))
    print(
        f"SCD1 + SCD2 merged ({report.crossings_per_type} per type) on {report.images} images, "
        f"seam-maps from {report.seam_map_source}: within {report.crossing_distance_px:g} px "
        f"precision {show(report.precision)}, recall {show(report.recall)}"
    )
    return 0


def run_evaluate(args: argparse.Namespace) -> int:
    from service.sfem.evaluate import evaluate_detector
    from service.sfem.inference import ModelLoadError

    if args.merge_with is not None:
        return run_evaluate_merge(args)
    try:
        report = evaluate_detector(
            args.model,
            args.data,
            sle=args.sle,
            crossing_distance_px=args.crossing_distance,
            line_thickness_px=args.line_thickness,
        )
    except (ValueError, FileNotFoundError, ModelLoadError) as exc:
        return fail(str(exc))
    write_report(args.out, report.model_dump_json(indent=2))
    print(f"{report.task} on {report.images} images of {report.dataset}")
    if report.task == "sle":
        print(
            f"seam-line IoU ({report.line_thickness_px:g} px lines): {show(report.seam_line_iou)}"
        )
    else:
        print(
            f"crossings within {report.crossing_distance_px:g} px: precision "
            f"{show(report.crossing_precision)}, recall {show(report.crossing_recall)}"
        )
    print(f"mAP@0.5: {show(report.map50)}")
    for c in report.per_class:
        if c.ground_truth or c.predictions:
            print(
                f"  {c.name:24s} AP@0.5 {show(c.ap50)}  gt {c.ground_truth}  pred {c.predictions}"
            )
    return 0

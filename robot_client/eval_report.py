"""The evaluation report of trials stored in the service: per step, each configuration's
mean ncov with its t-based 95 % interval, and the right-tailed Welch's t-test of H1 "the
reference configuration (``sis``) beats it" (paper, Tables I and II), as ``report.md``.

The input is the trials as ``GET /v1/trials`` answers them. Only counted trials (closed,
no step other than ``ok``) enter, padded steps included, as in the service's statistics.
Computed with scipy.stats.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy import stats


@dataclass(frozen=True)
class StepSummary:
    n: int
    mean: float | None
    ci95: tuple[float, float] | None


def step_ncovs(trials: Sequence[Mapping], max_steps: int) -> list[list[float]]:
    """ncov per step index 1..max_steps over the counted trials."""
    out: list[list[float]] = [[] for _ in range(max_steps)]
    for trial in trials:
        if not trial.get("counted"):
            continue
        for step in trial["steps"]:
            index, ncov = step["index"], step.get("ncov")
            if 1 <= index <= max_steps and ncov is not None and math.isfinite(ncov):
                out[index - 1].append(float(ncov))
    return out


def summarize(values: Sequence[float]) -> StepSummary:
    x = np.asarray(values, dtype=float)
    if x.size == 0:
        return StepSummary(0, None, None)
    mean = float(x.mean())
    if x.size < 2:
        return StepSummary(int(x.size), mean, None)
    sem = float(stats.sem(x))
    if sem == 0.0:
        return StepSummary(int(x.size), mean, (mean, mean))
    lo, hi = stats.t.interval(0.95, df=x.size - 1, loc=mean, scale=sem)
    return StepSummary(int(x.size), mean, (float(lo), float(hi)))


def welch_greater(a: Sequence[float], b: Sequence[float]) -> float | None:
    """p of the right-tailed Welch's t-test, H1: mean(a) > mean(b); None below two a side."""
    if len(a) < 2 or len(b) < 2:
        return None
    p = float(stats.ttest_ind(a, b, equal_var=False, alternative="greater").pvalue)
    return None if math.isnan(p) else p


def _num(x: float | None) -> str:
    return "—" if x is None else f"{x:.3f}"


def render(
    by_config: Mapping[str, Sequence[Mapping]],
    *,
    max_steps: int,
    command: str,
    reference: str = "sis",
) -> str:
    """``report.md``: the command, the per-step table of means and intervals, the p-values."""
    values = {name: step_ncovs(trials, max_steps) for name, trials in by_config.items()}
    steps = range(1, max_steps + 1)
    lines = ["# Evaluation", "", "Made by:", "", "```", command, "```", ""]
    lines += ["## Mean ncov per step (95 % interval, counted trials n)", ""]
    lines.append("| configuration | " + " | ".join(f"step {t}" for t in steps) + " |")
    lines.append("|---|" + "---|" * max_steps)
    for name, per_step in values.items():
        cells = []
        for v in per_step:
            s = summarize(v)
            ci = "" if s.ci95 is None else f" [{s.ci95[0]:.3f}, {s.ci95[1]:.3f}]"
            cells.append(f"{_num(s.mean)}{ci} (n={s.n})")
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    others = [name for name in values if name != reference]
    if reference in values and others:
        lines += ["", f"## Right-tailed Welch's t-test p, H1: {reference} beats it (ncov)", ""]
        lines.append("| against | " + " | ".join(f"step {t}" for t in steps) + " |")
        lines.append("|---|" + "---|" * max_steps)
        for name in others:
            ps = [welch_greater(a, b) for a, b in zip(values[reference], values[name], strict=True)]
            lines.append(f"| {name} | " + " | ".join(_num(p) for p in ps) + " |")
    return "\n".join(lines) + "\n"

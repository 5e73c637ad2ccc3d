"""The paper's episode loop on a cell, against the SIS service (Sec. IV-B and V-B).

A trial starts from a fair configuration: Randomize repeats until ncov < 0.4 (Sec.
V-A-2). Then up to ``max_steps`` episode steps: the camera image goes to
``POST /v1/grasp``, the cell runs Grasp&Fling on the answered pair, a new image goes to
``POST /v1/coverage``, and the step (CSST, pair, ncov, IoU, outcome) is written. The
trial stops early once the garment is flattened (ncov reaches ``flattened_ncov``; the
service pads the remaining steps, Sec. V-B-2) or after a failure, or after a step whose
image gave no candidate pair (the outcome ``no_candidates``; such trials are not counted
by the decision matrix), and is closed. Writes go through the outbox, so a
service that goes away only delays them; calls whose answer the loop needs (grasp,
coverage) wait for the service to come back, up to ``service_wait_s``, at the pace of its
``Retry-After`` when it gives one. Only when the service answers that it has no detector
(the ``detector-not-available`` problem, not any 503: with its database down the loop
waits) does a cell that knows its ground-truth seams (the simulated cell) send them as
``candidates``, and the trial's policy then says ``+gt-seams``.
"""

from __future__ import annotations

import functools
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol, TypeVar

import numpy as np
from tqdm import tqdm

from robot_client.cell import Cell
from robot_client.outbox import Outbox
from robot_client.params import PrimitiveParams
from robot_client.reach import cell_reach
from robot_client.service_client import (
    NO_CANDIDATE_PAIR_PROBLEM,
    Coverage,
    GraspDecision,
    NoDetector,
    ServiceClient,
    ServiceRejected,
    ServiceUnreachable,
    StepRecord,
    TrialClose,
    TrialCreate,
    encode_png,
)
from sis_contract.policies import GT_SEAMS_SUFFIX, MASK_POLICIES, SEEDED_POLICIES

log = logging.getLogger(__name__)

# The mask policies choose on the garment mask, not on seams: the loop always sends them
# the image (ground-truth seams mean nothing to them, so no +gt-seams). The seeded
# policies' choice is random: the loop sends each grasp a seed of its own stream.

T = TypeVar("T")


class EpisodeError(RuntimeError):
    """The loop cannot go on (no detector and no ground truth, no ncov, service gone)."""


class RandomizeFailed(EpisodeError):
    """Randomize did not bring ncov under the threshold; the trial is skipped."""


_SEGMENT_FIELDS = ("type", "orientation", "x1", "y1", "x2", "y2", "confidence")
_CROSSING_FIELDS = ("type", "x", "y", "w", "h", "confidence")


def api_candidates(ground_truth: dict) -> dict:
    """Ground-truth labels in the item shapes of the grasp API (other keys dropped)."""

    def pick(item: dict, fields: tuple[str, ...]) -> dict:
        return {k: item[k] for k in fields if item.get(k) is not None}

    return {
        "segments": [pick(s, _SEGMENT_FIELDS) for s in ground_truth.get("segments", [])],
        "crossings": [pick(c, _CROSSING_FIELDS) for c in ground_truth.get("crossings", [])],
    }


class EpisodeCell(Protocol):
    """What the loop needs from a cell (``robot_client.cell.Cell`` provides it).

    A cell may also have ``empty_table``, a callable giving its table without the garment
    (the simulated cell's), which the loop posts as the cell's background at start.
    """

    name: str
    ground_truth: Callable[[], dict] | None  # the simulated cell's seams, in image pixels
    flat_image: Callable[[], np.ndarray] | None  # the simulated cell's flattened garment

    def capture(self) -> np.ndarray: ...
    def grasp_and_fling(self, left_px, right_px): ...
    def randomize(self, grasp_px): ...


@dataclass
class TrialResult:
    trial_id: str | None
    policy: str
    initial_ncov: float | None = None
    randomize_tries: int = 0
    steps: list[StepRecord] = field(default_factory=list)
    flattened_early: bool = False
    skipped: str | None = None  # why no trial was run

    @property
    def final_ncov(self) -> float | None:
        return self.steps[-1].ncov if self.steps else None


class EpisodeRunner:
    """Runs trials of the episode loop on ``cell`` (see the module docstring)."""

    def __init__(
        self,
        cell: EpisodeCell,
        client: ServiceClient,
        outbox: Outbox,
        *,
        policy: str = "sis",
        garment_id: str | None = None,
        params: PrimitiveParams | None = None,
        seed: int | None = None,
        service_wait_s: float = 600.0,
        poll_s: float = 2.0,
    ) -> None:
        self.cell = cell
        self.client = client
        self.outbox = outbox
        self.policy = policy
        self.garment_id = garment_id
        self.params = params or PrimitiveParams()
        self.rng = np.random.default_rng(seed)
        # the random policies' grasp seeds: a stream apart, so Randomize draws the same
        # numbers whichever policy runs (a comparison starts each trial from one state)
        self.grasp_rng = np.random.default_rng(None if seed is None else [seed, 1])
        self.service_wait_s = service_wait_s
        self.poll_s = poll_s
        self.use_ground_truth = False
        # True: beside each step's pair, the pair the same policy chooses on the cell's
        # ground-truth seams of the same image (``gt_pair`` of the step's extra)
        self.compare_ground_truth = False
        # True: each step's image goes with the seam-map the service's detectors draw of it
        # (``sis demo``), for the dashboard
        self.post_seam_maps = False
        # False: no switch to ground-truth seams when the service has no detector (an
        # evaluation whose configuration names the detector must not change its label)
        self.fallback_to_ground_truth = True
        self._retry_after: float | None = None  # the last Retry-After of a failed flush

    # --- the service, waited for ---------------------------------------------------
    def _flush(self) -> bool:
        self._retry_after = None
        if not len(self.outbox):
            return True
        result = self.outbox.flush(self.client)
        for reason in result.rejected:
            log.error("the service refused a stored write: %s", reason)
        self._retry_after = result.retry_after
        return result.complete

    def _pause_s(self, retry_after: float | None) -> float:
        """The poll interval, or the service's Retry-After (capped as the client caps it)."""
        if retry_after is None:
            return self.poll_s
        return max(self.poll_s, min(retry_after, self.client.max_retry_after_s))

    def _wait_for(self, what: str, call: Callable[[], T]) -> T:
        """``call`` once the service answers; the outbox is replayed first, in order."""
        deadline = time.monotonic() + self.service_wait_s
        while True:
            try:
                if self._flush():
                    return call()
                pause = self._pause_s(self._retry_after)
            except ServiceUnreachable as exc:
                log.warning("%s: service unavailable (%s)", what, exc)
                pause = self._pause_s(exc.retry_after)
            if time.monotonic() >= deadline:
                raise EpisodeError(
                    f"{what}: the service at {self.client.base_url} did not answer for "
                    f"{self.service_wait_s:.0f} s; {len(self.outbox)} writes wait in {self.outbox.path}"
                )
            time.sleep(min(pause, max(0.0, deadline - time.monotonic()) + self.poll_s))

    def _measure(self, image: np.ndarray) -> tuple[Coverage, float]:
        """The service's coverage of ``image`` and its ncov, which the loop cannot go on without."""
        coverage = self._wait_for(
            "coverage", lambda: self.client.coverage(image, self.garment_id, self.cell.name)
        )
        if coverage.ncov is None:
            raise EpisodeError(
                "the service gives no ncov for this image: register the flattened garment "
                "(POST /v1/garments) and pass its id as --garment-id"
            )
        return coverage, coverage.ncov

    def _ground_truth(self) -> dict:
        """The cell's ground-truth seams of what its camera sees now."""
        if self.cell.ground_truth is None:
            raise EpisodeError("the cell offers no ground-truth seams")
        return self.cell.ground_truth()

    def _grasp(self, image: np.ndarray) -> GraspDecision:
        seed = int(self.grasp_rng.integers(2**31 - 1)) if self.policy in SEEDED_POLICIES else None

        def decide() -> GraspDecision:
            given = None
            if self.use_ground_truth and self.policy not in MASK_POLICIES:
                given = api_candidates(self._ground_truth())
            return self.client.grasp(
                image, self.policy, self.cell.name, self.garment_id, seed=seed, candidates=given
            )

        try:
            return self._wait_for("grasp", decide)
        except NoDetector as exc:
            if (
                self.use_ground_truth
                or self.cell.ground_truth is None
                or not self.fallback_to_ground_truth
            ):
                raise EpisodeError(
                    f"the service has no seam detector ({exc}) and the cell offers no ground-truth seams"
                ) from exc
            log.warning("the service has no detector: sending the cell's ground-truth seams")
            self.use_ground_truth = True
            return self._wait_for("grasp", decide)

    def _ground_truth_pair(self, image: np.ndarray) -> dict | None:
        """What the policy chooses on the cell's ground-truth seams of ``image`` (placed on
        its cloth as the detections are): csst, left and right, or the reason there is no
        pair; None when there is nothing to compare (no ground truth, a mask or seeded
        policy, or the trial runs on ground truth already)."""
        if (
            not self.compare_ground_truth
            or self.use_ground_truth
            or self.cell.ground_truth is None
            or self.policy in MASK_POLICIES
            or self.policy in SEEDED_POLICIES
        ):
            return None
        given = api_candidates(self.cell.ground_truth())
        try:
            pair = self._wait_for(
                "grasp on ground truth",
                lambda: self.client.grasp(
                    image, self.policy, self.cell.name, self.garment_id, candidates=given
                ),
            )
        except ServiceRejected as exc:
            if exc.problem_type != NO_CANDIDATE_PAIR_PROBLEM:
                raise EpisodeError(f"the service refused the ground-truth grasp: {exc}") from exc
            return {"none": str(exc)[:200]}
        return {
            "csst": list(pair.csst) if pair.csst else None,
            "left": [round(pair.left.x, 1), round(pair.left.y, 1)],
            "right": [round(pair.right.x, 1), round(pair.right.y, 1)],
        }

    @property
    def trial_policy(self) -> str:
        oracle = self.use_ground_truth and self.policy not in MASK_POLICIES
        return self.policy + (GT_SEAMS_SUFFIX if oracle else "")

    # --- the loop --------------------------------------------------------------------
    def randomize(self) -> tuple[np.ndarray, float, int]:
        """Randomize until ncov < threshold (Sec. V-A-2); returns the image, its ncov, tries."""
        params = self.params.randomize
        image = self.cell.capture()
        _, ncov = self._measure(image)
        tries = 0
        while ncov >= params.ncov_threshold:
            if tries >= params.max_repeats:
                raise RandomizeFailed(
                    f"Randomize left ncov at {ncov:.2f} after {tries} tries (needs < {params.ncov_threshold})"
                )
            mask = self._wait_for(
                "garment mask", functools.partial(self.client.garment_mask, image, self.cell.name)
            )
            ys, xs = np.nonzero(mask)
            if len(xs) == 0:
                raise RandomizeFailed("Randomize: the service sees no garment in the image")
            pick = int(self.rng.integers(len(xs)))
            outcome = self.cell.randomize((float(xs[pick]), float(ys[pick])))
            tries += 1
            if not outcome.ok:
                log.warning("Randomize try %d: %s (%s)", tries, outcome.outcome, outcome.detail)
            image = self.cell.capture()
            _, ncov = self._measure(image)
        return image, ncov, tries

    def run_trial(self) -> TrialResult:
        trial = self.params.trial
        try:
            image, ncov, tries = self.randomize()
        except RandomizeFailed as exc:
            log.error("trial skipped: %s", exc)
            return TrialResult(None, self.trial_policy, skipped=str(exc))
        result = TrialResult(None, self.trial_policy, initial_ncov=ncov, randomize_tries=tries)
        for index in range(1, trial.max_steps + 1):
            try:
                decision = self._grasp(image)
            except ServiceRejected as exc:
                if exc.problem_type != NO_CANDIDATE_PAIR_PROBLEM:
                    raise EpisodeError(f"the service refused the grasp request: {exc}") from exc
                # The perception found no candidate pair: nothing was grasped, so this is
                # the step's own outcome, not a grasp failure; the trial ends with it.
                self._ensure_trial(result)
                extra: dict[str, object] = {"reason": str(exc)}
                gt_pair = self._ground_truth_pair(image)
                if gt_pair is not None:
                    extra["gt_pair"] = gt_pair
                step = StepRecord(index=index, ncov=ncov, outcome="no_candidates", extra=extra)
                self._record(result, step)
                break
            self._ensure_trial(result)
            gt_pair = self._ground_truth_pair(image)
            decided_on = image
            outcome = self.cell.grasp_and_fling(
                (decision.left.x, decision.left.y), (decision.right.x, decision.right.y)
            )
            image = self.cell.capture()
            coverage, ncov = self._measure(image)
            extra = {"score": decision.score, "matrix_version": decision.matrix_version}
            if gt_pair is not None:
                extra["gt_pair"] = gt_pair
            # which segmentation reference the service used ("background": the cell's table)
            extra["coverage_reference"] = coverage.reference
            if outcome.detail:
                extra["detail"] = outcome.detail
            if outcome.left_table is not None and outcome.right_table is not None:
                extra["table_m"] = {"left": outcome.left_table, "right": outcome.right_table}
            if outcome.stretch_reason:
                extra["stretch"] = {
                    "reason": outcome.stretch_reason,
                    "width_m": outcome.stretch_width_m,
                }
            if getattr(outcome, "fling_shift_m", None) is not None:
                # the fling was shifted this far (x, y) to stay inside the workspaces
                extra["fling_shift_m"] = outcome.fling_shift_m
            step = StepRecord(
                index=index,
                csst=decision.csst,
                left=decision.left,
                right=decision.right,
                ncov=ncov,
                iou=coverage.iou,
                outcome=outcome.outcome,
                extra=extra,
            )
            self._record(result, step, decided_on)
            if not outcome.ok:
                break
            if ncov >= trial.flattened_ncov:
                result.flattened_early = index < trial.max_steps
                break
        trial_id = self._ensure_trial(result)
        self.outbox.close_trial(trial_id, TrialClose(flattened_early=result.flattened_early))
        self._try_flush()
        return result

    def _ensure_trial(self, result: TrialResult) -> str:
        """The trial's id, the trial created once its policy is known (after the first
        grasp answer)."""
        if result.trial_id is not None:
            return result.trial_id
        result.policy = self.trial_policy
        body = TrialCreate(
            policy=result.policy,
            cell=self.cell.name,
            garment_id=self.garment_id,
            max_steps=self.params.trial.max_steps,
        )
        result.trial_id = self.outbox.create_trial(body)
        self._try_flush()
        return result.trial_id

    def _record(
        self, result: TrialResult, step: StepRecord, image: np.ndarray | None = None
    ) -> None:
        """Write a step, then the image its grasp was decided on (for the dashboard)."""
        trial_id = self._ensure_trial(result)
        result.steps.append(step)
        self.outbox.post_step(trial_id, step)
        if image is not None:
            seam_map = self._seam_map(image) if self.post_seam_maps else None
            self.outbox.post_step_image(trial_id, step.index, encode_png(image), seam_map)
        self._try_flush()

    def _seam_map(self, image: np.ndarray) -> bytes | None:
        """The service's seam-map of ``image``; None (and a warning) when it has none to
        give (no detector: a trial on ground-truth seams), so the step keeps its image."""
        if self.use_ground_truth:
            return None
        try:
            return self._wait_for("seam map", lambda: self.client.seam_map(image))
        except (ServiceRejected, NoDetector) as exc:
            log.warning("no seam-map for the step: %s", exc)
            return None

    def _try_flush(self) -> None:
        """Deliver now if the service answers; otherwise the writes wait in the outbox."""
        if not self._flush():
            log.warning("%d writes wait in the outbox %s", len(self.outbox), self.outbox.path)

    def ensure_background(self) -> bool:
        """Post the cell's empty-table image as its segmentation background, if it has one.

        A real cell's background is captured by the operator with the table cleared; the
        simulated cell renders its table without the garment and posts it itself, so that
        the service's garment masks (and ncov) use the reference path. True if posted.
        """
        empty_table = getattr(self.cell, "empty_table", None)
        if empty_table is None:
            return False
        image = empty_table()
        self._wait_for(
            "posting the cell's background",
            lambda: self.client.set_background(self.cell.name, image),
        )
        log.info("posted the empty table as the background of cell %s", self.cell.name)
        return True

    def ensure_reach(self) -> bool:
        """Register where the cell's arms can grasp (``robot_client.reach``), so that the
        service offers only pairs the cell can execute; a cell without a calibration and
        safety limits (a test's stand-in) registers none. True if registered."""
        if not isinstance(self.cell, Cell):
            return False
        reach = cell_reach(self.cell)
        self._wait_for(
            "registering the cell's reach", lambda: self.client.set_reach(self.cell.name, reach)
        )
        log.info("registered the reach of cell %s", self.cell.name)
        return True

    def ensure_garment(self) -> str:
        """The garment id for ncov: the given one, or the cell's flattened garment registered.

        A real cell's garment is registered by the operator (``POST /v1/garments``); the
        simulated cell knows its flattened state and registers it itself.
        """
        if self.garment_id is None:
            if self.cell.flat_image is None:
                raise EpisodeError(
                    "no garment reference: register the flattened garment (POST /v1/garments) "
                    "and pass its id as --garment-id"
                )
            image = self.cell.flat_image()
            self.garment_id = self._wait_for(
                "garment registration",
                lambda: self.client.register_garment(
                    f"{self.cell.name}-garment", "tshirt", image, self.cell.name
                ),
            )
            log.info("registered the cell's flattened garment as %s", self.garment_id)
        return self.garment_id

    def run(self, trials: int) -> list[TrialResult]:
        """``trials`` trials with a progress bar; at the end the outbox is delivered."""
        self.ensure_background()  # first: the garment's goal mask then uses it too
        self.ensure_reach()
        self.ensure_garment()
        results = []
        with tqdm(range(trials), desc="trials", unit="trial") as bar:
            for _ in bar:
                result = self.run_trial()
                results.append(result)
                if result.final_ncov is not None:
                    bar.set_postfix(ncov=f"{result.final_ncov:.3f}", steps=len(result.steps))
        self._wait_for("delivering the outbox", lambda: None)
        return results

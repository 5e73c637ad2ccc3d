"""Parameters of the motion primitives: the single source of truth.

The real cell's planners (``robot_client.motion``) and the simulated cell
(``robot_client.sim``) both read these models, so a change here changes both.
Values follow the paper (Sec. V-A): stretching stops at 0.8 N, Randomize releases from
0.78 m and repeats until ncov < 0.4, trials have at most five steps.
"""

from __future__ import annotations

from pydantic import BaseModel, Field


class RandomizeParams(BaseModel):
    """Randomize (paper, Sec. V-A-2): grasp a random garment point, lift, release."""

    lift_height_m: float = Field(0.78, gt=0, description="Release height above the table")
    ncov_threshold: float = Field(0.4, gt=0, le=1, description="Repeat until ncov is below this")
    max_repeats: int = Field(10, ge=1, description="Give up (and report) after this many tries")
    lift_speed_m_s: float = Field(
        1.0,
        gt=0,
        description="Peak speed of a lift (Randomize and Grasp&Fling), half the arms' 2 m/s",
    )


class FlingParams(BaseModel):
    """Grasp&Fling (paper, Sec. V-A-1), after FlingBot: lift, stretch, fling, lay down."""

    lift_height_m: float = Field(
        0.80,
        gt=0,
        description="Height of the grippers while stretching: a T-shirt held by its shoulders "
        "hangs 0.66 m, so its hem clears the table",
    )
    stretch_force_n: float = Field(0.8, gt=0, description="Stop stretching at this pulling force")
    max_width_m: float = Field(0.9, gt=0, description="Width cap of the stretch")
    stretch_speed_m_s: float = Field(0.08, gt=0)
    stretch_timeout_s: float = Field(6.0, gt=0)
    fling_forward_m: float = Field(0.35, gt=0, description="Forward stroke of the fling")
    fling_height_m: float = Field(
        0.88, gt=0, description="Top of the fling stroke (under the arms' 0.90 m workspace)"
    )
    fling_duration_s: float = Field(0.6, gt=0, description="Quintic forward stroke duration")
    lay_down_backward_m: float = Field(
        0.70,
        gt=0,
        description="Backward travel while laying down: about the hanging length, so that the "
        "garment is laid out along the table rather than dropped onto its hem",
    )
    lay_down_height_m: float = Field(0.03, ge=0, description="Height at which the grippers release")
    workspace_margin_m: float = Field(
        0.02,
        ge=0,
        description="A fling that would pass this close to an arm's workspace edge (or beyond) "
        "is shifted, garment held as stretched, until its whole path keeps this far inside "
        "(or is centred in the room there is, when that is less)",
    )
    lay_down_duration_s: float = Field(
        1.1,
        gt=0,
        description="Quintic lay-down duration: 1.1 m of travel from the stroke's top peaks "
        "at 1.9 m/s, under the arms' 2 m/s",
    )
    settle_timeout_s: float = Field(5.0, gt=0)


class TrialParams(BaseModel):
    max_steps: int = Field(5, ge=1, le=20, description="Episode steps per trial (paper: 5)")
    flattened_ncov: float = Field(
        0.95, gt=0, le=1, description="Stop early and pad once ncov reaches this"
    )


class PrimitiveParams(BaseModel):
    randomize: RandomizeParams = RandomizeParams()
    fling: FlingParams = FlingParams()
    trial: TrialParams = TrialParams()

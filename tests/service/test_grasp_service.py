"""The grasp service's candidates (service/grasp/candidates.py): the SFEM's dicts and a
request's JSON candidates become the contract's typed candidates in one function, and the
response echoes them as they came."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from service.dmim.select import candidates_from
from service.grasp.candidates import Offered, offered
from sis_contract.api import Candidates
from sis_contract.candidates import CrossingCandidate, SegmentCandidate
from sis_contract.vocabulary import UnknownTypeError

# What SeamPipeline.detect returns for one image (service/sfem/inference.py, SeamResult)
DETECTED = {
    "segments": [
        {
            "type": "inward",
            "orientation": "up_diagonal",
            "x1": 103.66950003889828,
            "y1": 79.04754990426959,
            "x2": 97.77436576954048,
            "y2": 80.63752501497348,
            "confidence": 0.9802611653383384,
        }
    ],
    "crossings": [
        {
            "type": "neck_point",
            "x": 111.80829451949901,
            "y": 106.29026368423217,
            "w": 14.242339521576321,
            "h": 14.242339521576321,
            "confidence": 0.3514701695376403,
        }
    ],
}


def test_the_detectors_candidates_come_back_as_they_were_found():
    typed = offered(DETECTED["segments"], DETECTED["crossings"])
    assert typed.segments == (SegmentCandidate(**DETECTED["segments"][0]),)
    assert typed.crossings == (CrossingCandidate(**DETECTED["crossings"][0]),)
    echo = typed.as_json()
    assert echo == DETECTED
    assert [list(s) for s in echo["segments"]] == [list(s) for s in DETECTED["segments"]]
    assert [list(c) for c in echo["crossings"]] == [list(c) for c in DETECTED["crossings"]]


def test_a_json_body_gets_its_defaults_and_the_same_echo():
    body = Candidates.model_validate(
        {
            "segments": [{"type": "solid", "x1": 0, "y1": 0, "x2": 10, "y2": 20}],
            "crossings": [{"type": "shoulder", "x": 5, "y": 6}],
        }
    )
    typed = offered(**body.model_dump())
    assert typed.as_json() == body.model_dump()
    assert typed.segments[0].orientation is None and typed.crossings[0].w == 0.0


def test_the_grasp_points_are_those_dmim_selects_among():
    typed = offered(DETECTED["segments"], DETECTED["crossings"])
    segment, crossing = candidates_from(typed.segments, typed.crossings)
    s = DETECTED["segments"][0]
    assert (segment.dm_type, segment.x, segment.y) == (
        "dotted",
        (s["x1"] + s["x2"]) / 2.0,
        (s["y1"] + s["y2"]) / 2.0,
    )
    assert (crossing.dm_type, crossing.x, crossing.y) == (
        "neck_point",
        111.80829451949901,
        106.29026368423217,
    )


def test_an_unknown_type_from_a_detector_is_named():
    with pytest.raises(UnknownTypeError, match="unknown crossing type 'collar'"):
        offered([], [{"type": "collar", "x": 1.0, "y": 2.0}])


def test_no_candidates_is_an_empty_offer():
    assert offered([], []) == Offered()
    assert Offered().as_json() == {"segments": [], "crossings": []}


def _png(width: int, height: int) -> bytes:
    """A blank grey PNG: no garment on it."""
    buf = io.BytesIO()
    Image.fromarray(np.full((height, width, 3), 200, np.uint8)).save(buf, format="PNG")
    return buf.getvalue()


def test_an_array_the_segmentation_cannot_read_is_answered_as_an_unusable_image(tmp_path):
    from service.api.routes.grasp import refused
    from service.coverage.segmentation import CoverageInputError
    from service.grasp.service import mask_decision
    from service.settings import Settings

    tiny = np.full((6, 6, 3), 200, np.uint8)  # under the segmentation's 8 px
    with pytest.raises(CoverageInputError, match="too small") as raised:
        mask_decision(Settings(data_dir=tmp_path), "mask-farthest", tiny, None, None, None, 0)
    problem = refused(raised.value)
    assert (problem.status, problem.title, problem.kind) == (
        422,
        "Unusable image",
        "unusable-image",
    )
    assert "too small" in problem.detail


def test_a_mask_baseline_on_a_blank_image_has_no_candidate_pair(client):
    r = client.post(
        "/v1/grasp",
        files={"image": ("x.png", _png(64, 64), "image/png")},
        data={"policy": "mask-farthest"},
    )
    assert r.status_code == 422, r.text
    assert (
        r.json()["type"].endswith("/no-candidate-pair") and r.json()["title"] == "No candidate pair"
    )


class TieredDetector:
    """Stands in for the SFEM pipeline in the Ab-SI ablation: one crossing at SCD2's alone
    threshold (no pair), and a second tier of two far apart on the shirt."""

    def __init__(self, fallback: list[dict]):
        self.fallback = fallback
        self.crossings_only: list[bool] = []

    def detect(self, image: np.ndarray, crossings_only: bool = False):
        from service.sfem.pipeline import SeamResult

        self.crossings_only.append(crossings_only)
        one = [{"type": "shoulder", "x": 300.0, "y": 200.0, "w": 8.0, "h": 8.0, "confidence": 0.6}]
        return SeamResult([], one, image, {"toy": 0.0}, None, self.fallback)


def shirt_png() -> bytes:
    image = np.full((480, 640, 3), (90, 110, 130), np.uint8)
    image[120:400, 160:480] = (200, 40, 40)
    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG")
    return buf.getvalue()


def post_image(client, policy: str):
    files = {"image": ("shirt.png", shirt_png(), "image/png")}
    return client.post("/v1/grasp", data={"policy": policy}, files=files)


def test_ab_si_chooses_among_the_second_tier_when_the_first_holds_no_pair(client):
    fallback = [
        {"type": "shoulder", "x": 200.0, "y": 160.0, "w": 8.0, "h": 8.0, "confidence": 0.1},
        {"type": "bottom_hem", "x": 440.0, "y": 370.0, "w": 8.0, "h": 8.0, "confidence": 0.08},
    ]
    client.app.state.pipeline = TieredDetector(fallback)
    r = post_image(client, "sis-no-seams")
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["csst"] == ["shoulder", "bottom_hem"]
    # the echo is the tier the pair was chosen among, its points placed on the shirt
    assert body["candidates"]["crossings"] == fallback
    assert 160 <= body["left"]["x"] < 480 and 120 <= body["left"]["y"] < 400
    assert client.app.state.pipeline.crossings_only == [True]


def test_without_a_second_tier_no_pair_is_still_a_422(client):
    client.app.state.pipeline = TieredDetector([])
    r = post_image(client, "sis-no-seams")
    assert r.status_code == 422, r.text
    assert r.json()["type"].endswith("/no-candidate-pair")
    # a second tier of one crossing holds no pair either: the first tier's refusal
    one = [{"type": "neck_point", "x": 320.0, "y": 130.0, "w": 8.0, "h": 8.0, "confidence": 0.1}]
    client.app.state.pipeline = TieredDetector(one)
    r = post_image(client, "sis-no-seams")
    assert r.status_code == 422, r.text
    assert "1 candidate(s)" in r.json()["detail"]

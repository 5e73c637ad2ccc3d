"""POST/GET of a step's images: storage as sent, thumbnails, manifests, and every refusal."""

from __future__ import annotations

import io

import pytest
from PIL import Image

from service.api.schemas import StepImages
from service.api.step_image_store import THUMBNAIL_SIDE
from tests.service.helpers import step_body

ROBOT = {"X-API-Key": "robot-key-12345"}
VIEWER = {"X-API-Key": "viewer-key-12345"}


def encoded(size=(640, 480), colour=(200, 90, 40), fmt="PNG", mode="RGB") -> bytes:
    buffer = io.BytesIO()
    Image.new(mode, size, colour).save(buffer, format=fmt)
    return buffer.getvalue()


def trial_with_steps(client, n=2, headers=None) -> str:
    r = client.post("/v1/trials", json={"source": "robot", "policy": "sis"}, headers=headers)
    assert r.status_code == 201, r.text
    trial = r.json()["id"]
    for i in range(1, n + 1):
        r = client.post(f"/v1/trials/{trial}/steps", json=step_body(i, 0.5), headers=headers)
        assert r.status_code == 201, r.text
    return trial


def upload(client, trial, index, image=None, seam_map=None, headers=None):
    files = {}
    if image is not None:
        files["image"] = ("image", image, "application/octet-stream")
    if seam_map is not None:
        files["seam_map"] = ("seam_map", seam_map, "application/octet-stream")
    return client.post(
        f"/v1/trials/{trial}/steps/{index}/images", files=files or None, headers=headers
    )


def assert_problem(response, status: int, kind: str, words: str) -> None:
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith("application/problem+json")
    body = response.json()
    assert body["type"].endswith("/" + kind), body
    assert words in body["detail"], body


def test_images_are_stored_as_sent_with_thumbnails_and_a_manifest(client, backend):
    trial = trial_with_steps(client)
    image, seam_map = encoded(), encoded(colour=(255, 0, 0))
    r = upload(client, trial, 1, image, seam_map)
    assert r.status_code == 201, r.text
    manifest = r.json()
    assert manifest["version"] == 1 and manifest["index"] == 1
    assert manifest["files"]["image"] == {
        "file": "step-1-image.png",
        "media_type": "image/png",
        "width": 640,
        "height": 480,
    }
    assert (manifest["files"]["thumbnail"]["width"], manifest["files"]["thumbnail"]["height"]) == (
        THUMBNAIL_SIDE,
        240,
    )
    for kind, sent in (("image", image), ("seam_map", seam_map)):
        got = client.get(f"/v1/trials/{trial}/steps/1/images/{kind}")
        assert got.status_code == 200
        assert got.headers["content-type"] == "image/png"
        assert got.content == sent
    thumb = client.get(f"/v1/trials/{trial}/steps/1/images/seam_map_thumbnail")
    assert thumb.headers["content-type"] == "image/jpeg"
    pixels = Image.open(io.BytesIO(thumb.content))
    assert pixels.format == "JPEG" and pixels.size == (320, 240)
    r, g, b = pixels.convert("RGB").getpixel((160, 120))
    assert r > 240 and g < 15 and b < 15
    # the manifest on disk is the typed file format
    on_disk = backend.data_dir / "trials" / trial / "step-1.json"
    assert StepImages.model_validate_json(on_disk.read_text()).model_dump(mode="json") == manifest


def test_a_tall_jpeg_keeps_its_format_and_aspect(client):
    trial = trial_with_steps(client, 1)
    r = upload(client, trial, 1, encoded((300, 900), fmt="JPEG"))
    assert r.status_code == 201, r.text
    files = r.json()["files"]
    assert files["image"]["file"] == "step-1-image.jpg"
    assert files["image"]["media_type"] == "image/jpeg"
    assert (files["thumbnail"]["width"], files["thumbnail"]["height"]) == (107, 320)
    assert "seam_map" not in files
    got = client.get(f"/v1/trials/{trial}/steps/1/images/image")
    assert got.headers["content-type"] == "image/jpeg"


def test_posting_again_replaces_the_images_and_drops_what_is_no_longer_sent(client, backend):
    trial = trial_with_steps(client, 1)
    assert upload(client, trial, 1, encoded(), encoded()).status_code == 201
    r = upload(client, trial, 1, encoded(fmt="JPEG"))
    assert r.status_code == 200, r.text
    assert set(r.json()["files"]) == {"image", "thumbnail"}
    assert_problem(
        client.get(f"/v1/trials/{trial}/steps/1/images/seam_map"), 404, "not-found", "no seam_map"
    )
    folder = backend.data_dir / "trials" / trial
    assert sorted(p.name for p in folder.iterdir()) == [
        "step-1-image.jpg",
        "step-1-thumbnail.jpg",
        "step-1.json",
    ]


def test_the_trials_images_are_listed_by_step(client):
    trial = trial_with_steps(client, 3)
    upload(client, trial, 3, encoded())
    upload(client, trial, 1, encoded())
    r = client.get(f"/v1/trials/{trial}/images")
    assert r.status_code == 200
    assert [m["index"] for m in r.json()] == [1, 3]
    other = trial_with_steps(client, 1)
    assert client.get(f"/v1/trials/{other}/images").json() == []


@pytest.mark.parametrize(
    ("data", "status", "words"),
    [
        (b"not an image at all", 415, "not a PNG or JPEG"),
        (encoded()[:200], 422, "corrupt or truncated"),
        (b"", 422, "empty"),
        (encoded(fmt="GIF"), 415, "unsupported image format GIF"),
        (encoded(mode="L", colour=128), 422, "grayscale"),
        (encoded((8, 8)), 422, "at least 16 pixels"),
    ],
)
def test_an_unusable_image_is_refused_and_nothing_is_stored(client, backend, data, status, words):
    trial = trial_with_steps(client, 1)
    assert_problem(upload(client, trial, 1, data), status, "unusable-image", words)
    assert not (backend.data_dir / "trials" / trial).exists()


def test_a_bad_seam_map_is_refused_with_the_image(client, backend):
    trial = trial_with_steps(client, 1)
    assert_problem(
        upload(client, trial, 1, encoded(), b"garbage"), 415, "unusable-image", "not a PNG"
    )
    assert_problem(
        upload(client, trial, 1, encoded(), encoded((320, 240))),
        422,
        "resolution-mismatch",
        "the seam_map is 320×240 but the image is 640×480",
    )
    assert not (backend.data_dir / "trials" / trial).exists()


def test_the_image_field_is_required(client):
    trial = trial_with_steps(client, 1)
    assert_problem(upload(client, trial, 1), 422, "invalid-request", "'image'")
    assert_problem(upload(client, trial, 1, seam_map=encoded()), 422, "invalid-request", "'image'")
    r = client.post(f"/v1/trials/{trial}/steps/1/images", json={"image": "x"})
    assert_problem(r, 422, "invalid-request", "'image'")


def test_an_unknown_trial_or_step_is_a_404(client):
    trial = trial_with_steps(client, 1)
    assert_problem(
        upload(client, "0123456789abcdef", 1, encoded()), 404, "not-found", "unknown trial"
    )
    assert_problem(upload(client, trial, 2, encoded()), 404, "not-found", "has no step 2")
    assert_problem(
        client.get(f"/v1/trials/{trial}/steps/2/images/image"), 404, "not-found", "no step 2"
    )
    assert_problem(
        client.get(f"/v1/trials/{trial}/steps/1/images/image"), 404, "not-found", "no image"
    )
    assert_problem(
        client.get("/v1/trials/0123456789abcdef/images"), 404, "not-found", "unknown trial"
    )
    r = upload(client, trial, 0, encoded())
    assert_problem(r, 422, "invalid-request", "index")
    r = client.get(f"/v1/trials/{trial}/steps/1/images/mask")
    assert_problem(r, 422, "invalid-request", "kind")


def test_writes_need_a_robot_key_and_reads_a_viewer_key(make_client):
    client = make_client(api_keys=["robot:robot-key-12345", "viewer:viewer-key-12345"])
    trial = trial_with_steps(client, 1, headers=ROBOT)
    assert_problem(upload(client, trial, 1, encoded()), 401, "missing-api-key", "X-API-Key")
    assert_problem(
        upload(client, trial, 1, encoded(), headers={"X-API-Key": "wrong-key-123"}),
        401,
        "invalid-api-key",
        "not valid",
    )
    assert_problem(
        upload(client, trial, 1, encoded(), headers=VIEWER), 403, "forbidden", "robot key"
    )
    assert upload(client, trial, 1, encoded(), headers=ROBOT).status_code == 201
    assert client.get(f"/v1/trials/{trial}/images", headers=VIEWER).status_code == 200
    path = f"/v1/trials/{trial}/steps/1/images/thumbnail"
    assert client.get(path, headers=VIEWER).status_code == 200
    assert_problem(client.get(path), 401, "missing-api-key", "X-API-Key")


def test_a_damaged_store_is_a_500_that_says_what_to_do(client, backend):
    trial = trial_with_steps(client, 2)
    upload(client, trial, 1, encoded())
    upload(client, trial, 2, encoded())
    folder = backend.data_dir / "trials" / trial
    (folder / "step-1.json").write_text('{"version": 1, "trial_id": ')  # truncated
    (folder / "step-2-image.png").unlink()
    assert_problem(
        client.get(f"/v1/trials/{trial}/steps/1/images/image"),
        500,
        "stored-file-unreadable",
        "post the step's images again",
    )
    assert_problem(
        client.get(f"/v1/trials/{trial}/images"), 500, "stored-file-unreadable", "step 1"
    )
    assert_problem(
        client.get(f"/v1/trials/{trial}/steps/2/images/image"),
        500,
        "stored-file-unreadable",
        "missing",
    )
    # posting again repairs it
    assert upload(client, trial, 1, encoded()).status_code == 200
    assert client.get(f"/v1/trials/{trial}/steps/1/images/image").status_code == 200


def test_a_manifest_of_another_version_is_not_read_as_this_one(client, backend):
    trial = trial_with_steps(client, 1)
    upload(client, trial, 1, encoded())
    path = backend.data_dir / "trials" / trial / "step-1.json"
    path.write_text(path.read_text().replace('"version": 1', '"version": 2'))
    assert_problem(
        client.get(f"/v1/trials/{trial}/steps/1/images/thumbnail"),
        500,
        "stored-file-unreadable",
        "manifest",
    )


def test_a_seam_map_sent_as_text_or_too_many_files_are_refused(client, backend):
    trial = trial_with_steps(client, 1)
    r = client.post(
        f"/v1/trials/{trial}/steps/1/images",
        files={"image": ("image", encoded(), "image/png")},
        data={"seam_map": "red lines"},
    )
    assert_problem(r, 422, "invalid-request", "'seam_map'")
    files = [("image", (f"image-{i}", encoded((16, 16)), "image/png")) for i in range(6)]
    r = client.post(f"/v1/trials/{trial}/steps/1/images", files=files)
    assert_problem(r, 400, "malformed-multipart", "Too many files")
    assert not (backend.data_dir / "trials" / trial).exists()

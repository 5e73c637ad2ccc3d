"""``sis-sim``: dataset and show through the command line, on the physics, coarse meshes."""

import json

import pytest
from PIL import Image

from robot_client.sim.cli import main
from robot_client.sim.dataset import SimMeta, check_dataset

COARSE = ["--edge-length", "0.1", "--imgsz", "128"]


@pytest.mark.slow
def test_dataset_command_writes_a_valid_dataset_from_the_physics(tmp_path, capsys):
    out = tmp_path / "ds"
    code = main(
        [
            "dataset",
            "--out",
            str(out),
            "--n",
            "2",
            "--garments",
            "tank",
            "--seed",
            "1",
            "--workers",
            "1",
            *COARSE,
        ]
    )
    assert code == 0
    assert "2 images" in capsys.readouterr().out
    assert check_dataset(out) == []
    metas = [
        SimMeta.model_validate(json.loads(p.read_text())["meta"])
        for p in sorted((out / "labels").glob("*.json"))
    ]
    assert [m.state for m in metas] == ["random", "fling1"]
    assert metas[0].category == "tank"
    # Randomize repeats until ncov < 0.4 (paper, Sec. V-A-2) or gives up after max_repeats
    assert 0 < metas[0].coverage.ncov < 1


def test_show_writes_a_picture(tmp_path, capsys):
    # the physics states are exercised by the dataset command above; flat needs none
    state = "flat"
    out = tmp_path / f"{state}.png"
    assert (
        main(
            [
                "show",
                "--out",
                str(out),
                "--garment",
                "tank",
                "--state",
                state,
                "--seed",
                "2",
                *COARSE,
            ]
        )
        == 0
    )
    assert "segments" in capsys.readouterr().out
    with Image.open(out) as im:
        # the render and the labelled render side by side, the legend below them
        from robot_client.sim.show import legend

        key = legend(2 * 128 + 4, scale=128 / 640)
        assert im.size == (2 * 128 + 4, 128 + key.size[1])


def test_unknown_garment_kind_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["dataset", "--out", str(tmp_path), "--n", "1", "--garments", "tshirt,poncho"])
    assert exc.value.code == 2
    assert "poncho" in capsys.readouterr().err


def test_bad_numbers_are_refused_with_the_field_named(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["dataset", "--out", str(tmp_path), "--n", "0", "--garments", "tshirt"])
    assert exc.value.code == 2
    assert "n_images" in capsys.readouterr().err


def test_an_unwritable_output_is_a_clear_error(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code = main(
        ["dataset", "--out", str(blocker / "ds"), "--n", "1", "--garments", "tank", *COARSE]
    )
    assert code == 1
    assert "sis-sim: error" in capsys.readouterr().err

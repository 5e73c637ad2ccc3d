"""bench/grasp_choice.py's parameter overrides: each reaches the world, bad ones are refused."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parents[2] / "bench" / "grasp_choice.py"
_SPEC = importlib.util.spec_from_file_location("grasp_choice", _PATH)
grasp_choice = importlib.util.module_from_spec(_SPEC)
_SPEC.loader.exec_module(grasp_choice)


def test_settings_reach_the_engine_the_fling_and_the_world():
    settings = grasp_choice.parse_settings(
        [
            "engine.air_drag=4.5",
            "fling.lift_height_m=0.8",
            "randomize.lift_speed_m_s=0.7",
            "world.grasp_noise_m=0",
        ]
    )
    world = grasp_choice.make_world("tshirt", 0.1, settings=settings)
    assert world.engine.params.air_drag == 4.5
    assert world.config.primitives.fling.lift_height_m == 0.8
    assert world.config.primitives.randomize.lift_speed_m_s == 0.7
    assert world.config.grasp_noise_m == 0
    default = grasp_choice.make_world("tshirt", 0.1)
    assert default.engine.params.air_drag != 4.5
    assert default.config.grasp_noise_m != 0


@pytest.mark.parametrize(
    ("item", "message"),
    [
        ("air_drag=4.5", "GROUP.NAME=VALUE"),
        ("engine.air_drag", "GROUP.NAME=VALUE"),
        ("motor.air_drag=1", "GROUP.NAME=VALUE"),
        ("engine.air_dreg=1", "no field 'air_dreg'"),
        ("fling.lift_height_m=high", "not JSON"),
    ],
)
def test_malformed_settings_are_refused_with_the_reason(item, message):
    with pytest.raises(ValueError, match=message):
        grasp_choice.parse_settings([item])


def test_a_setting_out_of_range_is_refused_before_the_run():
    with pytest.raises(ValueError, match="air_drag"):
        grasp_choice.parse_settings(["engine.air_drag=-1"])


def test_unknown_choices_are_refused(capsys):
    with pytest.raises(SystemExit):
        grasp_choice.main(["--seeds", "0", "--choices", "shoulders,elbows"])
    assert "unknown choices in --choices: elbows" in capsys.readouterr().err


_VPATH = _PATH.with_name("fling_variants.py")
_VSPEC = importlib.util.spec_from_file_location("fling_variants", _VPATH)
fling_variants = importlib.util.module_from_spec(_VSPEC)
_VSPEC.loader.exec_module(fling_variants)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--choices", "shoulders,elbows"], "unknown choices in --choices: elbows"),
        (["--steps", "0"], "at least 1"),
        (["--set", "engine.air_dreg=1"], "no field 'air_dreg'"),
    ],
)
def test_the_variant_bench_refuses_bad_arguments_before_simulating(argv, message, capsys):
    with pytest.raises(SystemExit):
        fling_variants.main(["--seeds", "0", *argv])
    assert message in capsys.readouterr().err

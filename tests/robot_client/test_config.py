"""The cell config file and the factory: the real backend built and connected over loopback."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image

from robot_client.calibration import fit_homography
from robot_client.cell import Cell
from robot_client.config import CellConfig, CellConfigError, build_cell, load_cell_config
from robot_client.drivers.ati import AtiRdtSensor
from robot_client.drivers.camera import FileCamera
from robot_client.drivers.denso import DensoArm, DensoHandGripper
from robot_client.drivers.modbus_gripper import ModbusGripper
from robot_client.executor import ThreadedExecutor
from robot_client.fakes.rc8 import FakeRC8
from robot_client.fakes.rdt import FakeRdtSensor
from robot_client.params import FlingParams

# Each fake RC8 starts at (350, 0, 450) mm in its base frame; with these base origins
# the tool points are at (0.35, -0.2, 0.45) and (0.85, -0.2, 0.45) on the table.
LEFT_BASE = (0.0, -0.2, 0.0)
RIGHT_BASE = (0.5, -0.2, 0.0)


def arm_section(name: str, port: int, base) -> str:
    return f"""
[denso.{name}]
name = "{name}"
host = "127.0.0.1"
port = {port}
max_tool_speed_m_s = 1.0
base_origin_m = [{base[0]}, {base[1]}, {base[2]}]
figure = 5
"""


def write_config(
    tmp_path, ports: dict, *, extra: str = "", gripper_kind: str = "denso_hand"
) -> str:
    fit_homography([[0, 0], [100, 0], [100, 100], [0, 100]], [[0, 0], [1, 0], [1, 1], [0, 1]]).save(
        tmp_path / "calibration.json"
    )
    Image.fromarray(np.zeros((8, 8, 3), np.uint8)).save(tmp_path / "frame.png")
    if gripper_kind == "denso_hand":
        grippers = "".join(
            f"""
[denso.{side}_gripper]
kind = "denso_hand"
options = {{ name = "{side}-hand", host = "127.0.0.1", port = {ports[side + "_arm"]}, settle_s = 0.0 }}
"""
            for side in ("left", "right")
        )
    else:
        grippers = "".join(
            f"""
[denso.{side}_gripper]
kind = "modbus"
options = {{ name = "{side}-hand", host = "127.0.0.1", port = 1502 }}
"""
            for side in ("left", "right")
        )
    text = f"""
format = "sis-cell"
version = 1
name = "lab-a"
backend = "denso"
calibration = "calibration.json"
outbox = "var/outbox.sqlite3"
home_left = [0.35, -0.17, 0.45]
home_right = [0.85, -0.17, 0.45]
{extra}
{arm_section("left_arm", ports["left_arm"], LEFT_BASE)}
{arm_section("right_arm", ports["right_arm"], RIGHT_BASE)}
{grippers}
[denso.left_ft]
name = "left-ft"
host = "127.0.0.1"
port = {ports["left_ft"]}
http_port = {ports["left_ft"]}

[denso.right_ft]
name = "right-ft"
host = "127.0.0.1"
port = {ports["right_ft"]}
http_port = {ports["right_ft"]}

[denso.camera]
kind = "file"
path = "frame.png"
"""
    path = tmp_path / "cell.toml"
    path.write_text(text)
    return path


DUMMY_PORTS = {"left_arm": 5007, "right_arm": 5008, "left_ft": 49152, "right_ft": 49153}


def test_a_toml_config_builds_the_denso_cell_without_connecting(tmp_path):
    config = load_cell_config(write_config(tmp_path, DUMMY_PORTS))
    assert config.calibration == tmp_path / "calibration.json"
    assert config.outbox == tmp_path / "var" / "outbox.sqlite3"
    assert config.denso.camera.path == tmp_path / "frame.png"
    cell = build_cell(config)
    assert isinstance(cell, Cell) and cell.name == "lab-a"
    assert isinstance(cell.left_arm, DensoArm) and cell.left_arm.config.port == 5007
    assert isinstance(cell.right_gripper, DensoHandGripper)
    assert isinstance(cell.left_ft, AtiRdtSensor) and isinstance(cell.camera, FileCamera)
    assert isinstance(cell.executor, ThreadedExecutor)
    assert cell.dt == pytest.approx(0.008)
    np.testing.assert_allclose(cell.calibration.pixel_to_table(50, 50), [0.5, 0.5, 0.0])


def test_the_same_config_in_json(tmp_path):
    toml_config = load_cell_config(write_config(tmp_path, DUMMY_PORTS, gripper_kind="modbus"))
    as_json = tmp_path / "cell.json"
    as_json.write_text(toml_config.model_dump_json())
    json_config = load_cell_config(as_json)
    assert json_config == toml_config
    assert isinstance(build_cell(json_config).left_gripper, ModbusGripper)


def test_params_and_limits_come_from_the_file(tmp_path):
    extra = """
[safety]
force_abort_n = 12.5
[primitives.fling]
stretch_force_n = 0.6
"""
    cell = build_cell(load_cell_config(write_config(tmp_path, DUMMY_PORTS, extra=extra)))
    assert cell.limits.force_abort_n == 12.5
    assert cell.params.fling.stretch_force_n == 0.6
    assert cell.params.fling.fling_height_m == FlingParams().fling_height_m  # the rest: params.py


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda t: t.replace('backend = "denso"', 'backend = "ur5"'), "backend"),
        (lambda t: t.replace("version = 1", "version = 2"), "version"),
        (lambda t: t.replace('name = "lab-a"', 'name = "lab-a"\nspeed = 3'), "speed: Extra inputs"),
        (lambda t: t.replace('calibration = "calibration.json"\n', ""), "needs a calibration file"),
        (lambda t: t[: t.index("[denso.left_arm]")], "needs a \\[denso\\] section"),
        (
            lambda t: t.replace("max_tool_speed_m_s = 1.0\n", "", 1),
            "denso.left_arm: max_tool_speed_m_s: Field required",
        ),
        (lambda t: t.replace('kind = "file"', 'kind = "webcam"'), "denso.camera.kind"),
        (lambda t: t.replace("[safety]", "").replace("format =", "format = ["), "not valid TOML"),
    ],
)
def test_config_errors_name_the_field(tmp_path, edit, message):
    path = write_config(tmp_path, DUMMY_PORTS)
    path.write_text(edit(path.read_text()))
    with pytest.raises(CellConfigError, match=message):
        build_cell(load_cell_config(path))


def test_missing_files_are_named(tmp_path):
    with pytest.raises(CellConfigError, match="cannot read cell config"):
        load_cell_config(tmp_path / "none.toml")
    other = tmp_path / "cell.yaml"
    other.write_text("backend: sim")
    with pytest.raises(CellConfigError, match=r"\.toml or \.json"):
        load_cell_config(other)
    path = write_config(tmp_path, DUMMY_PORTS)
    (tmp_path / "calibration.json").unlink()
    with pytest.raises(CellConfigError, match="cannot read calibration file"):
        build_cell(load_cell_config(path))
    broken = tmp_path / "broken.json"
    broken.write_text('{"backend": "denso", ')
    with pytest.raises(CellConfigError, match="not valid JSON"):
        load_cell_config(broken)


def test_a_sim_config_needs_no_device_sections():
    config = CellConfig.model_validate({"backend": "sim"})
    assert config.sim is not None and config.denso is None and config.calibration is None
    assert json.loads(config.model_dump_json())["version"] == 1


def test_the_denso_cell_connects_to_fake_controllers_and_sensors(tmp_path):
    with (
        FakeRC8(variables={"IO48": False, "IO64": False, "IO65": False}) as left_rc8,
        FakeRC8(variables={"IO48": False, "IO64": False, "IO65": False}) as right_rc8,
        FakeRdtSensor() as left_ft,
        FakeRdtSensor() as right_ft,
    ):
        ports = {
            "left_arm": left_rc8.port,
            "right_arm": right_rc8.port,
            "left_ft": left_ft.address[1],
            "right_ft": right_ft.address[1],
        }
        cell = build_cell(load_cell_config(write_config(tmp_path, ports)))
        with cell:
            np.testing.assert_allclose(
                cell.left_arm.tool_position(), [0.35, -0.17, 0.45], atol=1e-6
            )
            np.testing.assert_allclose(
                cell.right_arm.tool_position(), [0.85, -0.17, 0.45], atol=1e-6
            )
            assert left_rc8.arm_taken and left_rc8.motor_on
            assert cell.capture().shape == (8, 8, 3)
            moves = left_rc8.calls_to("Robot_Execute", "slvMove")
            assert moves, "the home move was not streamed"
        assert not left_rc8.arm_taken and not right_rc8.motor_on
        assert left_rc8.live_handles() == {} and right_rc8.live_handles() == {}


def test_the_shipped_example_configs_are_valid(tmp_path):
    from pathlib import Path

    configs = Path(__file__).resolve().parents[2] / "robot_client" / "configs"
    real = load_cell_config(configs / "denso-cell.example.toml")
    assert real.backend == "denso" and real.calibration == configs / "calibration.json"
    assert real.fling_start_xy == (0.60, 0.25)
    assert real.denso.right_gripper.kind == "modbus"
    # building it needs the calibration the operator makes; with one, every driver config passes
    fit_homography([[0, 0], [1, 0], [1, 1], [0, 1]], [[0, 0], [1, 0], [1, 1], [0, 1]]).save(
        tmp_path / "calibration.json"
    )
    real = real.model_copy(update={"calibration": tmp_path / "calibration.json"})
    # this machine has no pypylon: the Basler camera says how to get it
    with pytest.raises(CellConfigError, match=r"denso\.camera: BaslerCamera needs pypylon"):
        build_cell(real)
    Image.fromarray(np.zeros((8, 8, 3), np.uint8)).save(tmp_path / "frame.png")
    camera = real.denso.camera.model_copy(update={"kind": "file", "path": tmp_path / "frame.png"})
    swapped = real.denso.model_copy(update={"camera": camera})
    with pytest.raises(
        CellConfigError, match=r"a file camera takes only name, not \['exposure_us'"
    ):
        build_cell(real.model_copy(update={"denso": swapped}))
    camera = camera.model_copy(update={"options": {"name": "replay"}})
    cell = build_cell(
        real.model_copy(update={"denso": real.denso.model_copy(update={"camera": camera})})
    )
    assert isinstance(cell.right_gripper, ModbusGripper) and cell.left_arm.config.figure == 5
    sim = load_cell_config(configs / "sim-cell.toml")
    assert sim.backend == "sim" and sim.name == "sim"

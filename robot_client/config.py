"""The cell config file and the factory that builds a ``Cell`` from it.

One file (TOML, or JSON) says which backend drives the cell: ``denso`` (two RC8 arms
over b-CAP, ATI wrist sensors over RDT, grippers on the RC8 hand I/O or Modbus (TCP or RTU), a
Basler, UVC (OpenCV) or file camera) or ``sim`` (the simulated cell). It also carries the
calibration file (whose measured arm bases take the place of the arm sections' nominal
ones), the safety limits, the primitive parameters and the home poses. Device sections
are validated by the drivers' own config models when the cell is built, so that the
drivers, and the simulator, are imported only for the backend in use. Relative paths in
the file are relative to the file's folder.

A minimal real cell, in TOML::

    format = "sis-cell"
    version = 1
    name = "lab-a"
    backend = "denso"
    calibration = "calibration.json"
    [denso.left_arm]       # robot_client.drivers.denso.DensoArmConfig
    host = "192.168.0.1"
    ...
"""

from __future__ import annotations

import json
import logging
import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from robot_client.calibration import Calibration, CalibrationError
from robot_client.cell import Cell
from robot_client.executor import ThreadedExecutor
from robot_client.motion import ApproachParams
from robot_client.params import PrimitiveParams
from robot_client.safety import SafetyLimits
from sis_contract.files import describe_validation_error

log = logging.getLogger(__name__)

Point3 = tuple[float, float, float]


class CellConfigError(ValueError):
    """A cell config that cannot be loaded or built; the message names the field."""


class GripperSection(BaseModel):
    model_config = ConfigDict(extra="forbid")

    kind: Literal["denso_hand", "modbus"] = Field(
        description="RC8 hand I/O (DensoHandGripperConfig) or Modbus TCP/RTU (ModbusGripperConfig,"
        " its map by name: generic, robotiq-2f-85, robotiq-2f-140)"
    )
    options: dict[str, Any] = Field(default_factory=dict, description="The driver's config")


class CameraSection(BaseModel):
    model_config = ConfigDict(extra="forbid")

    kind: Literal["file", "basler", "opencv"]
    path: Path | None = Field(None, description="file camera: an image or a folder of images")
    options: dict[str, Any] = Field(
        default_factory=dict,
        description="basler: BaslerCameraConfig; opencv: OpenCVCameraConfig (a UVC camera)",
    )


class DensoBackend(BaseModel):
    """The real cell's devices; each section is its driver's config model."""

    model_config = ConfigDict(extra="forbid")

    left_arm: dict[str, Any] = Field(description="DensoArmConfig of the left arm")
    right_arm: dict[str, Any] = Field(description="DensoArmConfig of the right arm")
    left_gripper: GripperSection
    right_gripper: GripperSection
    left_ft: dict[str, Any] = Field(description="AtiSensorConfig of the left wrist")
    right_ft: dict[str, Any] = Field(description="AtiSensorConfig of the right wrist")
    camera: CameraSection


class SimBackend(BaseModel):
    """The simulated cell: ``options`` go to ``robot_client.sim.cell.SimCell``."""

    model_config = ConfigDict(extra="forbid")

    options: dict[str, Any] = Field(default_factory=dict)


class CellConfig(BaseModel):
    """The cell config file (format ``sis-cell``, version 1)."""

    model_config = ConfigDict(extra="forbid")

    format: Literal["sis-cell"] = "sis-cell"
    version: Literal[1] = 1
    name: str = Field("cell", min_length=1, max_length=100, description="The cell's name in trials")
    backend: Literal["sim", "denso"]
    calibration: Path | None = Field(
        None, description="Calibration file; the sim derives one from its camera when None"
    )
    outbox: Path = Field(Path("outbox.sqlite3"), description="Undelivered writes wait here")
    safety: SafetyLimits = SafetyLimits()
    primitives: PrimitiveParams = PrimitiveParams()
    approach: ApproachParams = ApproachParams()
    home_left: Point3 = (0.3, 0.0, 0.3)
    home_right: Point3 = (0.9, 0.0, 0.3)
    randomize_release_xy: tuple[float, float] | None = Field(
        None, description="The fixed release point of Randomize; None: above the grasp point"
    )
    fling_start_xy: tuple[float, float] | None = Field(
        None,
        description="Where the stretch and fling start (the grippers' midpoint); None: where lifted",
    )
    bias_hold_s: float = Field(0.3, ge=0, description="Hold before zeroing the wrist sensors")
    denso: DensoBackend | None = None
    sim: SimBackend | None = None

    @model_validator(mode="after")
    def _backend_section(self) -> CellConfig:
        if self.backend == "denso":
            if self.denso is None:
                raise ValueError("backend 'denso' needs a [denso] section")
            if self.calibration is None:
                raise ValueError("backend 'denso' needs a calibration file (sis-robot calibrate)")
        if self.backend == "sim" and self.sim is None:
            self.sim = SimBackend()
        return self


def _resolve(base: Path, path: Path | None) -> Path | None:
    if path is None or path.is_absolute():
        return path
    return base / path


def load_cell_config(path: Path) -> CellConfig:
    """Read a ``.toml`` or ``.json`` cell config, resolving its relative paths."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise CellConfigError(f"cannot read cell config {path}: {exc.strerror}") from exc
    try:
        if path.suffix.lower() == ".toml":
            data = tomllib.loads(raw.decode("utf-8"))
        elif path.suffix.lower() == ".json":
            data = json.loads(raw)
        else:
            raise CellConfigError(f"{path}: a cell config is a .toml or .json file")
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CellConfigError(f"{path} is not valid {path.suffix[1:].upper()}: {exc}") from exc
    try:
        config = CellConfig.model_validate(data)
    except ValidationError as exc:
        raise CellConfigError(f"{path}: {_describe(exc)}") from exc
    base = path.parent
    updates: dict[str, Any] = {
        "calibration": _resolve(base, config.calibration),
        "outbox": _resolve(base, config.outbox),
    }
    if config.denso is not None and config.denso.camera.path is not None:
        camera = config.denso.camera.model_copy(
            update={"path": _resolve(base, config.denso.camera.path)}
        )
        updates["denso"] = config.denso.model_copy(update={"camera": camera})
    return config.model_copy(update=updates)


def _describe(exc: ValidationError) -> str:
    return describe_validation_error(exc, limit=3, top="the file")


def _driver_config(model: type[BaseModel], section: dict[str, Any], where: str) -> Any:
    try:
        return model.model_validate(section)
    except ValidationError as exc:
        raise CellConfigError(f"{where}: {_describe(exc)}") from exc


def _load_calibration(path: Path) -> Calibration:
    try:
        return Calibration.load(path)
    except CalibrationError as exc:
        raise CellConfigError(str(exc)) from exc


def build_cell(config: CellConfig) -> Cell:
    """The ``Cell`` that ``config`` describes; nothing is connected yet (``Cell.connect``)."""
    if config.backend == "denso":
        return _build_denso(config)
    return _build_sim(config)


def _cell(config: CellConfig, devices: dict[str, Any], **extra: Any) -> Cell:
    options: dict[str, Any] = {
        "limits": config.safety,
        "params": config.primitives,
        "approach": config.approach,
        "home_left": config.home_left,
        "home_right": config.home_right,
        "randomize_release_xy": config.randomize_release_xy,
        "fling_start_xy": config.fling_start_xy,
        "bias_hold_s": config.bias_hold_s,
        "name": config.name,
    }
    # A backend may fill what the file leaves open (the sim knows its table).
    options.update({k: v for k, v in extra.items() if options.get(k) is None})
    return Cell(**devices, **options)


def _build_denso(config: CellConfig) -> Cell:
    from robot_client.drivers.ati import AtiRdtSensor, AtiSensorConfig
    from robot_client.drivers.denso import DensoArm

    section, calibration_path = config.denso, config.calibration
    if section is None or calibration_path is None:  # CellConfig's validator refuses both
        raise CellConfigError("backend 'denso' needs a [denso] section and a calibration file")
    calibration = _load_calibration(calibration_path)
    left = DensoArm(denso_arm_config(config, "left", calibration))
    right = DensoArm(denso_arm_config(config, "right", calibration))
    grippers = [
        _build_gripper(section.left_gripper, "denso.left_gripper"),
        _build_gripper(section.right_gripper, "denso.right_gripper"),
    ]
    devices = {
        "left_arm": left,
        "right_arm": right,
        "left_gripper": grippers[0],
        "right_gripper": grippers[1],
        "left_ft": AtiRdtSensor(_driver_config(AtiSensorConfig, section.left_ft, "denso.left_ft")),
        "right_ft": AtiRdtSensor(
            _driver_config(AtiSensorConfig, section.right_ft, "denso.right_ft")
        ),
        "camera": build_camera(section.camera),
        "calibration": calibration,
        "executor": ThreadedExecutor(left, right),
    }
    return _cell(config, devices)


def denso_arm_config(config: CellConfig, side: Literal["left", "right"], calibration: Calibration):
    """One arm's ``DensoArmConfig``, its base frame taken from the calibration file when
    ``sis-robot calibrate touch`` measured it there (the file's values are then nominal)."""
    from robot_client.drivers.denso import DensoArmConfig

    section = dict(getattr(config.denso, f"{side}_arm"))
    measured = calibration.arm_bases.get(side)
    if measured is not None:
        section["base_origin_m"] = measured.origin_m
        section["base_yaw_deg"] = measured.yaw_deg
        log.info(
            "%s arm base from the calibration file, measured %s (touch RMS %.2f mm)",
            side,
            measured.measured_at.date().isoformat(),
            measured.rms_error_mm,
        )
    return _driver_config(DensoArmConfig, section, f"denso.{side}_arm")


def _build_gripper(section: GripperSection, where: str):
    if section.kind == "denso_hand":
        from robot_client.drivers.denso import DensoHandGripper, DensoHandGripperConfig

        return DensoHandGripper(_driver_config(DensoHandGripperConfig, section.options, where))
    from robot_client.drivers.modbus_gripper import ModbusGripper, ModbusGripperConfig

    return ModbusGripper(_driver_config(ModbusGripperConfig, section.options, where))


def build_camera(section: CameraSection):
    """The camera a ``[denso.camera]`` section describes, opened."""
    from robot_client.drivers.camera import (
        BaslerCamera,
        BaslerCameraConfig,
        CameraError,
        FileCamera,
    )

    try:
        if section.kind == "file":
            if section.path is None:
                raise CellConfigError("denso.camera: a file camera needs a path")
            unknown = sorted(set(section.options) - {"name"})
            if unknown:
                raise CellConfigError(
                    f"denso.camera.options: a file camera takes only name, not {unknown}"
                )
            return FileCamera(section.path, **section.options)
        if section.kind == "opencv":
            from robot_client.drivers.camera_opencv import OpenCVCamera, OpenCVCameraConfig

            uvc = _driver_config(OpenCVCameraConfig, section.options, "denso.camera.options")
            return OpenCVCamera(uvc)
        options = _driver_config(BaslerCameraConfig, section.options, "denso.camera.options")
        return BaslerCamera(options)
    except CameraError as exc:
        raise CellConfigError(f"denso.camera: {exc}") from exc


def _build_sim(config: CellConfig) -> Cell:
    try:
        from robot_client.sim.cell import SimCell
    except ImportError as exc:
        raise CellConfigError(f"the sim backend cannot be loaded: {exc}") from exc

    try:
        sim = SimCell(**(config.sim or SimBackend()).options)
    except (TypeError, ValueError) as exc:
        raise CellConfigError(f"sim.options: {exc}") from exc
    calibration = (
        _load_calibration(config.calibration)
        if config.calibration is not None
        else sim.calibration()
    )
    # the world's own choices: release over the table centre, stretch behind it
    return _cell(config, {**sim.devices(), "calibration": calibration}, **sim.cell_options())

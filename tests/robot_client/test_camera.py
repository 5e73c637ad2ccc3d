"""The file camera on small images written by the test, and the Basler camera's
behaviour without pypylon and around a stand-in for pypylon's API."""

# The stand-in for pypylon mirrors its CamelCase method names.
# ruff: noqa: N802

from __future__ import annotations

import sys
import types

import numpy as np
import pytest
from PIL import Image

from robot_client.devices import Camera
from robot_client.drivers.camera import BaslerCamera, BaslerCameraConfig, CameraError, FileCamera


def _write(path, value: int, size=(6, 4), mode="RGB"):
    Image.new(mode, size, (value, 255 - value, 7) if mode == "RGB" else value).save(path)
    return path


def test_file_camera_cycles_the_folder_in_name_order(tmp_path):
    _write(tmp_path / "b.png", 20)
    _write(tmp_path / "a.png", 10)
    _write(tmp_path / "c.jpg", 30)  # lossy, so only the shape is compared below
    (tmp_path / "notes.txt").write_text("not an image")
    camera = FileCamera(tmp_path)
    assert isinstance(camera, Camera)
    frames = [camera.capture() for _ in range(4)]
    assert [f.shape for f in frames] == [(4, 6, 3)] * 4
    assert all(f.dtype == np.uint8 for f in frames)
    assert frames[0][0, 0].tolist() == [10, 245, 7]
    assert frames[1][0, 0].tolist() == [20, 235, 7]
    assert camera.last_path == tmp_path / "a.png"
    np.testing.assert_array_equal(frames[3], frames[0])


def test_file_camera_serves_a_single_file_and_converts_to_rgb(tmp_path):
    camera = FileCamera(_write(tmp_path / "grey.png", 90, mode="L"))
    first, second = camera.capture(), camera.capture()
    assert first.shape == (4, 6, 3)
    assert (first == 90).all()
    np.testing.assert_array_equal(first, second)


def test_a_missing_folder_is_a_clear_error(tmp_path):
    with pytest.raises(CameraError, match=r"does not exist"):
        FileCamera(tmp_path / "nowhere")


def test_a_folder_without_images_is_a_clear_error(tmp_path):
    (tmp_path / "readme.md").write_text("x")
    with pytest.raises(CameraError, match=r"has no images"):
        FileCamera(tmp_path)


def test_a_file_that_is_not_an_image_is_a_clear_error(tmp_path):
    notes = tmp_path / "readme.md"
    notes.write_text("x")
    with pytest.raises(CameraError, match=r"is not an image"):
        FileCamera(notes)


def test_a_truncated_image_is_a_clear_error(tmp_path):
    good = _write(tmp_path / "frame.png", 50, size=(64, 64))
    good.write_bytes(good.read_bytes()[:40])
    camera = FileCamera(tmp_path)
    with pytest.raises(CameraError, match=r"cannot read image .*frame\.png"):
        camera.capture()


def test_basler_camera_without_pypylon_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "pypylon", None)  # makes the import fail
    with pytest.raises(CameraError, match=r"pip install 'sis\[basler\]'"):
        BaslerCamera(BaslerCameraConfig())


def test_basler_config_refuses_unknown_keys():
    with pytest.raises(ValueError, match="exposure_ms"):
        BaslerCameraConfig(exposure_ms=8)


def _stand_in_pypylon(frames: list[np.ndarray | None], serials: tuple[str, ...] = ("40012345",)):
    """A minimal stand-in for the parts of pypylon the driver calls."""
    genicam = types.ModuleType("pypylon.genicam")
    pylon = types.ModuleType("pypylon.pylon")

    class GenericException(Exception):
        pass

    class DeviceInfo:
        serial = None

        def SetSerialNumber(self, serial):
            self.serial = serial

    class Factory:
        def CreateFirstDevice(self, info=None):
            serial = info.serial if info else serials[0]
            if serial not in serials:
                raise GenericException(
                    "No device is available or no device contains the provided device info properties."
                )
            return serial

    class GrabResult:
        def __init__(self, array):
            self.array, self.released = array, False

        def GrabSucceeded(self):
            return self.array is not None

        def GetErrorDescription(self):
            return "Payload data has been discarded"

        def GetErrorCode(self):
            return 0xE1000014

        def Release(self):
            self.released = True

    class InstantCamera:
        def __init__(self, device):
            self.device, self.opened = device, False
            self.ExposureTime = types.SimpleNamespace(Value=None)
            self.results = []
            pylon.opened.append(self)

        def Open(self):
            self.opened = True

        def Close(self):
            self.opened = False

        def GrabOne(self, timeout_ms):
            if not frames:
                raise GenericException(f"Grab timed out after {timeout_ms} ms")
            self.results.append(GrabResult(frames.pop(0)))
            return self.results[-1]

    class ImageFormatConverter:
        def Convert(self, result):
            return types.SimpleNamespace(GetArray=lambda: result.array)

    genicam.GenericException = GenericException
    pylon.TlFactory = types.SimpleNamespace(GetInstance=Factory)
    pylon.DeviceInfo, pylon.InstantCamera = DeviceInfo, InstantCamera
    pylon.ImageFormatConverter = ImageFormatConverter
    pylon.PixelType_RGB8packed, pylon.OutputBitAlignment_MsbAligned = "RGB8packed", "MsbAligned"
    pylon.opened = []
    package = types.ModuleType("pypylon")
    package.genicam, package.pylon = genicam, pylon
    return package


@pytest.fixture
def pypylon(monkeypatch):
    def install(frames, **kwargs):
        package = _stand_in_pypylon(frames, **kwargs)
        monkeypatch.setitem(sys.modules, "pypylon", package)
        monkeypatch.setitem(sys.modules, "pypylon.pylon", package.pylon)
        monkeypatch.setitem(sys.modules, "pypylon.genicam", package.genicam)
        return package.pylon

    return install


def test_basler_camera_opens_by_serial_and_grabs_rgb(pypylon):
    frame = np.arange(4 * 6 * 3, dtype=np.uint8).reshape(4, 6, 3)
    pylon = pypylon([frame, None])
    config = BaslerCameraConfig(serial_number="40012345", exposure_us=8000)
    with BaslerCamera(config) as camera:
        assert isinstance(camera, Camera)
        np.testing.assert_array_equal(camera.capture(), frame)
        with pytest.raises(CameraError, match=r"grab failed: Payload data .*0xE1000014"):
            camera.capture()
        with pytest.raises(CameraError, match=r"no frame within 2000 ms"):
            camera.capture()
    (opened,) = pylon.opened
    assert opened.device == "40012345"
    assert opened.ExposureTime.Value == 8000
    assert all(r.released for r in opened.results)
    assert not opened.opened and not camera.is_connected
    with pytest.raises(CameraError, match=r"closed: call connect\(\) first"):
        camera.capture()
    camera.connect()
    assert opened.opened and camera.is_connected
    camera.close()


def test_basler_camera_with_an_unknown_serial_is_a_clear_error(pypylon):
    pypylon([])
    with pytest.raises(CameraError, match=r"cannot open a Basler camera \(serial 999\)"):
        BaslerCamera(BaslerCameraConfig(serial_number="999"))

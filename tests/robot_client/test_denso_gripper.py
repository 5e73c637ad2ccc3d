"""The RC8 hand-I/O gripper against the fake RC8's controller variables over loopback b-CAP."""

from __future__ import annotations

import pytest

from robot_client.devices import Gripper
from robot_client.drivers.bcap import E_CAO_OBJECT_NOTFOUND, BcapConnectionError, BcapError
from robot_client.drivers.denso import DensoHandGripper, DensoHandGripperConfig
from robot_client.fakes.rc8 import FakeRC8


@pytest.fixture
def rc8():
    with FakeRC8(variables={"IO64": False, "IO65": True, "IO48": False, "IO70": False}) as fake:
        yield fake


def _config(rc8: FakeRC8, **overrides) -> DensoHandGripperConfig:
    fields = dict(name="left-hand", host=rc8.host, port=rc8.port, timeout_s=1.0, settle_s=0.0)
    fields.update(overrides)
    return DensoHandGripperConfig(**fields)


def _puts(rc8: FakeRC8) -> list[tuple[str, object]]:
    """(variable name, value) of every Variable_PutValue, in order."""
    return [(c.target, c.args[1]) for c in rc8.calls_to("Variable_PutValue")]


@pytest.fixture
def gripper(rc8):
    with DensoHandGripper(_config(rc8)) as gripper:
        yield gripper


def test_grip_drives_the_hand_outputs_and_reads_the_holding_input(gripper, rc8):
    assert isinstance(gripper, Gripper)
    rc8.set_variable("IO48", True)
    assert gripper.grip() is True
    assert rc8.variables["IO64"].value is True
    assert rc8.variables["IO65"].value is False
    # the open line drops before the close line rises
    assert _puts(rc8) == [("IO65", False), ("IO64", True)]


def test_grip_on_nothing_reports_not_holding(gripper, rc8):
    assert gripper.grip() is False
    assert gripper.is_holding() is False


def test_release_drives_the_other_way(gripper, rc8):
    gripper.grip()
    gripper.release()
    assert rc8.variables["IO64"].value is False
    assert rc8.variables["IO65"].value is True
    assert _puts(rc8)[-2:] == [("IO64", False), ("IO65", True)]


def test_variable_names_and_the_holding_level_are_configurable(rc8):
    config = _config(rc8, close_variable="IO70", open_variable=None, holding_level=False)
    with DensoHandGripper(config) as gripper:
        assert gripper.grip() is True  # IO48 is off, and off means holding here
        assert rc8.variables["IO70"].value is True
        gripper.release()
        assert rc8.variables["IO70"].value is False
    assert [c.args[1] for c in rc8.calls_to("Controller_GetVariable")] == ["IO70", "IO48"]


def test_close_releases_every_handle(rc8):
    gripper = DensoHandGripper(_config(rc8))
    gripper.connect()
    assert gripper.is_connected
    assert len(rc8.live_handles()) == 4  # the controller and three variables
    gripper.close()
    assert not gripper.is_connected
    assert rc8.live_handles() == {}
    assert [c.function for c in rc8.calls[-5:]] == [
        "Variable_Release",
        "Variable_Release",
        "Variable_Release",
        "Controller_Disconnect",
        "ServiceStop",
    ]
    with pytest.raises(BcapConnectionError, match="left-hand is not connected"):
        gripper.grip()
    gripper.close()  # closing again is a no-op


def test_a_variable_the_controller_lacks_fails_connect_cleanly(rc8):
    gripper = DensoHandGripper(_config(rc8, holding_variable="IO99"))
    with pytest.raises(BcapError, match=r"Controller_GetVariable\(IO99\)") as info:
        gripper.connect()
    assert info.value.hresult == E_CAO_OBJECT_NOTFOUND
    assert rc8.live_handles() == {}


def test_a_dropped_connection_raises_a_clear_error(gripper, rc8):
    rc8.drop_after(1)
    with pytest.raises(BcapConnectionError, match="closed the b-CAP connection"):
        gripper.is_holding()

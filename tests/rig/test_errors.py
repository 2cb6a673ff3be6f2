"""Missing devices and bad rig configs give one clear error naming the device or the key."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from typing import Any

import pytest

from mitas_cli.main import main
from mitas_data.errors import ConfigError, UsageError
from mitas_data.rig import DeviceError, load_rig_config, record_rig

from .conftest import rig_file


def test_a_camera_index_that_does_not_open_names_the_device(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    def edit(d: dict[str, Any]) -> None:
        d["sources"]["wrist"] = {"kind": "uvc", "device": 57, "model": "RealSense D435"}

    rig = rig_file(tmp_path, edit)
    code = main(["record", "--rig", str(rig), "--duration", "1", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code != 0
    assert "wrist (RealSense D435, camera 57)" in err and "does not open" in err
    assert "Traceback" not in err
    assert not list((tmp_path / "o").glob("*.mcap*"))  # nothing half-written


def _dvs(d: dict[str, Any]) -> None:
    d["sources"]["evetac"] = {"kind": "dvs", "width": 640, "height": 480, "ba_filter_ms": 2.0}


def _franka(d: dict[str, Any]) -> None:
    d["robot"] = {"kind": "franka", "host": "10.0.0.2"}
    d["teleop"] = {"kind": "none"}


def _spacemouse(d: dict[str, Any]) -> None:
    d["teleop"] = {"kind": "spacemouse"}


@pytest.mark.parametrize(
    ("module", "edit", "device", "extra"),
    [
        ("dv_processing", _dvs, "evetac (iniVation DVXplorer Mini (Evetac)", "dv"),
        ("franky", _franka, "robot (Franka, 10.0.0.2)", "franka"),
        ("pyspacemouse", _spacemouse, "teleop (SpaceMouse)", "spacemouse"),
    ],
)
def test_an_absent_driver_or_device_names_the_device_and_the_extra(
    tmp_path: Path, module: str, edit: Any, device: str, extra: str
) -> None:
    rig = rig_file(tmp_path, edit)
    with pytest.raises(DeviceError) as info:
        record_rig(load_rig_config(rig), tmp_path / "o", duration_s=1.0)
    msg = info.value.render()
    assert device in msg, msg
    if importlib.util.find_spec(module) is None:
        assert f"install mitas[{extra}]" in msg, msg
        assert info.value.hint == f"pip install 'mitas[{extra}]'"
    else:  # the driver is installed here: no device is attached to this machine
        assert "does not open" in msg or "not found" in msg or "no SpaceMouse" in msg, msg
    assert not list((tmp_path / "o").glob("*.mcap*"))


def _set(section: str, key: str, value: Any) -> Any:
    def edit(d: dict[str, Any]) -> None:
        table = d
        for part in section.split("."):
            table = table[part]
        table[key] = value

    return edit


@pytest.mark.parametrize(
    ("edit", "where"),
    [
        (_set("recording", "jpeg_quality", 900), "recording.jpeg_quality"),
        (_set("sources.gelsight", "crop", 0.6), "sources.gelsight.crop"),
        (_set("sources.wrist", "kind", "webcam"), "sources.wrist.kind"),
        (_set("sources.evetac", "packet_size", 3), "sources.evetac: unknown key(s) packet_size"),
        (_set("sources.wrist", "path", "no/such.avi"), "sources.wrist.path"),
        (_set("robot", "task", "juggling"), "robot.task"),
        (_set("teleop", "kind", "joystick"), "teleop.kind"),
        (_set("sources.evetac", "frames_hz", "fast"), "sources.evetac.frames_hz: must be float"),
    ],
)
def test_bad_configs_name_file_and_key(tmp_path: Path, edit: Any, where: str) -> None:
    rig = rig_file(tmp_path, edit)
    with pytest.raises(ConfigError) as info:
        record_rig(load_rig_config(rig), tmp_path / "o", duration_s=1.0)
    assert where in info.value.render() and str(rig) in info.value.render(), info.value


def test_missing_source_and_broken_toml(tmp_path: Path) -> None:
    rig = rig_file(tmp_path, lambda d: d["sources"].pop("gelsight"))
    with pytest.raises(ConfigError, match=r"sources\.gelsight: missing"):
        load_rig_config(rig)
    bad = tmp_path / "bad.toml"
    bad.write_text("name = \n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_rig_config(bad)
    with pytest.raises(ConfigError, match="no such rig config"):
        load_rig_config(tmp_path / "absent.toml")


def test_unattended_needs_a_duration_and_keyboard_teleop_a_terminal(tmp_path: Path) -> None:
    cfg = load_rig_config(rig_file(tmp_path, lambda d: None))
    with pytest.raises(UsageError, match="--duration"):
        record_rig(cfg, tmp_path / "o")
    kb = load_rig_config(rig_file(tmp_path, lambda d: d.update(teleop={"kind": "keyboard"})))
    with pytest.raises(DeviceError, match="needs a terminal"):
        record_rig(kb, tmp_path / "o", duration_s=1.0)


def test_an_unknown_expert_style_in_the_teleop_table_names_the_key(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    def edit(d: dict[str, Any]) -> None:
        d["teleop"] = {"kind": "expert", "style": "nope"}

    rig = rig_file(tmp_path, edit)
    code = main(["record", "--rig", str(rig), "--duration", "1", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code != 0 and "unknown key_insertion expert 'nope'" in err and "teleop" in err
    assert "Traceback" not in err
    assert not list((tmp_path / "o").glob("*.mcap*"))

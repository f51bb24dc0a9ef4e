from pathlib import Path

import pytest

from magvla_data.rig.config import RigConfigError, load_rig_config

EXAMPLE = Path(__file__).resolve().parents[2] / "docs" / "examples" / "rig.yaml"


def test_documented_example_loads() -> None:
    cfg = load_rig_config(EXAMPLE)
    assert [m.device_id for m in cfg.manipulators] == [1, 2]
    assert [h.name for h in cfg.haptics] == ["Left Touch", "Right Touch"]
    assert cfg.mapping[0].scale_ticks_per_mm == 200 and cfg.camera.width == 1280 and cfg.episode_button == 2


def test_toml_works_too(tmp_path: Path) -> None:
    toml = tmp_path / "rig.toml"
    toml.write_text(
        "um_per_tick = 0.5\n[manipulators.left]\ndevice_id = 1\n[manipulators.right]\ndevice_id = 2\n"
        '[haptics.left]\nname = "L"\n[haptics.right]\nname = "R"\n[mapping.left]\n[mapping.right]\n'
    )
    cfg = load_rig_config(toml)
    assert cfg.um_per_tick == 0.5 and cfg.haptics[1].name == "R"


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (("device_id: 2", "device_id: 1"), "different device ids"),
        (("scale_ticks_per_mm: 200          #", "scale_ticks_per_mm: -1          #"), "mapping.left: ArmMappingConfig"),
        (("fourcc: MJPG", "fourcc: MJPEG"), "camera: fourcc must have 4 characters"),
        (("control_hz: 120", "control_hz: 50"), "control_hz must be >= 100"),
        (("  left: {name: Left Touch}", "  left: {nam: Left Touch}"), "haptics.left: unknown field 'nam'"),
        (("control_hz: 120", "control_hz: fast"), "control_hz: expected a number, got 'fast'"),
        (("group: 0", "group: abc"), "sensapex.group: expected an integer, got 'abc'"),
        (("control_hz: 120", "control_hz: .nan"), "control_hz: expected a number, got nan"),
        (("device_id: 2", "device_id: true"), "manipulators.right: device_id: expected an integer, got True"),
        (("fourcc: MJPG", "fourcc: [M, J]"), "camera: fourcc: expected a string"),
        (("  left: {name: Left Touch}", "  left: {name: 7}"), "haptics.left: name: expected a string, got 7"),
    ],
)
def test_bad_configs_name_the_file_and_the_field(tmp_path: Path, edit: tuple[str, str], message: str) -> None:
    text = EXAMPLE.read_text()
    assert edit[0] in text
    bad = tmp_path / "rig.yaml"
    bad.write_text(text.replace(edit[0], edit[1], 1))
    with pytest.raises(RigConfigError, match=message) as info:
        load_rig_config(bad)
    assert str(bad) in str(info.value)


def test_not_yaml_and_wrong_suffix(tmp_path: Path) -> None:
    (tmp_path / "a.yaml").write_text("manipulators: [unclosed")
    with pytest.raises(RigConfigError, match="not valid YAML"):
        load_rig_config(tmp_path / "a.yaml")
    (tmp_path / "a.json").write_text("{}")
    with pytest.raises(RigConfigError, match=r"\.yaml, \.yml or \.toml"):
        load_rig_config(tmp_path / "a.json")


def test_um_per_px_is_part_of_the_camera_config_and_reaches_the_labeller(tmp_path: Path) -> None:
    """A hardware session's image scale comes from its rig config, not the labeller's 5 um/px default."""
    from magvla_data.labels.labeller import LabelerConfig, _um_per_px
    from magvla_data.record.reader import RawEpisode
    from magvla_data.rig.config import load_rig_config, rig_config_dict

    example = Path(__file__).resolve().parents[2] / "docs" / "examples" / "rig.yaml"
    path = tmp_path / "rig.yaml"
    path.write_text(example.read_text().replace("um_per_px: 5.0", "um_per_px: 2.5"))
    config = load_rig_config(path)
    assert config.camera.um_per_px == 2.5
    episode = RawEpisode(
        path=tmp_path / "e.mcap", meta={"rig_config": rig_config_dict(config)}, end=None, complete=True
    )
    assert _um_per_px(episode, LabelerConfig()) == 2.5  # what the hardware recorder writes is what labels use
    for bad in ("0", "-1", "abc", ".nan"):
        path.write_text(example.read_text().replace("um_per_px: 5.0", f"um_per_px: {bad}"))
        with pytest.raises(RigConfigError, match="um_per_px"):
            load_rig_config(path)

"""The build's settings (dataset/config.py): the paper's defaults, and each field checked when made."""

import pytest

from magvla_data.dataset.config import DEFAULT_CRF, VIDEO_CODECS, BuildConfig, DatasetBuildError
from magvla_data.errors import BadInput, ConfigError


def test_the_defaults_are_the_papers_split_at_10_hz() -> None:
    config = BuildConfig()
    assert config.ratio == (60, 9, 6) and config.fps == 10 and config.vcodec == "libsvtav1" and config.gop == 10
    assert set(DEFAULT_CRF) == set(VIDEO_CODECS) and issubclass(DatasetBuildError, BadInput)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("history_s", -1.0, "--history-s must be in 0..10 s"),
        ("history_s", 10.5, "--history-s must be in 0..10 s"),
        ("duplicates", "merge", "--duplicates must be one of refuse, drop, keep"),
        ("vcodec", "vp9", "--vcodec must be one of h264, libsvtav1, hevc"),
        ("preset", "ultrafast", "--preset for libsvtav1 must be one of 0, 1, .* 13, got 'ultrafast'"),
        ("preset", "14", "--preset for libsvtav1 must be one of"),
        ("gop", 0, "--gop must be in 1..300 frames"),
        ("gop", 301, "--gop must be in 1..300 frames"),
        ("fps", 7, "fps must divide the camera's 30 Hz"),
        ("fps", 0, "fps must divide the camera's 30 Hz"),
        ("tolerance_s", 0.0, "tolerance_s must be in"),
        ("tolerance_s", 0.05, "tolerance_s must be in"),
    ],
)
def test_a_field_out_of_range_is_named(field: str, value: object, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        BuildConfig(**{field: value})  # type: ignore[arg-type]


def test_edges_that_are_in_range_build() -> None:
    BuildConfig(history_s=0.0, gop=1, fps=30, tolerance_s=0.016)
    BuildConfig(history_s=10.0, gop=300, fps=1, duplicates="keep", vcodec="h264")


def test_the_preset_reaches_the_encoder_in_each_codecs_own_terms_and_the_card_names_it(sim_ds) -> None:
    from magvla_data.dataset.write import encoder_config

    assert encoder_config(BuildConfig()).preset == 12  # LeRobot's own default for libsvtav1, as before
    assert encoder_config(BuildConfig(preset="8")).preset == 8
    assert encoder_config(BuildConfig(vcodec="h264")).preset is None  # x264's medium
    assert encoder_config(BuildConfig(vcodec="hevc", preset="veryslow")).preset == "veryslow"
    with pytest.raises(ConfigError, match="--preset for h264 must be one of ultrafast, .*veryslow, got '8'"):
        BuildConfig(vcodec="h264", preset="8")
    import json

    card = (sim_ds / "README.md").read_text()  # the shared dataset: h264 ultrafast (tests/synthetic.FAST_VIDEO)
    assert "video codec h264, preset ultrafast (key frame every 10 frames)" in card
    assert json.loads((sim_ds / "split.json").read_text())["summary"]["preset"] == "ultrafast"

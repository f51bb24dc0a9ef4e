"""Options bound from the config dataclasses (cli/config_options.py): one definition of each option."""

import dataclasses
import enum
import re
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from cli.config_options import config_options, field_help
from cli.main import app
from magvla_data.dataset.config import BuildConfig
from magvla_data.record.corrections import CorrectionConfig
from magvla_data.record.sim_recorder import SimRecordConfig
from magvla_model.presets import TrainOptions
from magvla_model.rollout_config import RolloutConfig, SelectConfig

runner = CliRunner()


def _options(command_name: str) -> dict:
    group = typer.main.get_command(app)
    command = group.commands[command_name]  # type: ignore[attr-defined]
    return {p.name: p for p in command.params if p.param_type_name == "option"}


# command -> (its config class, option renames, fields not on the command line, fields with a converted default)
BOUND = {
    "build-dataset": (
        BuildConfig, {"ratio": "split", "select": "episodes"}, ("fps", "tolerance_s"), {"ratio": "60:9:6"}
    ),
    "rollout": (
        RolloutConfig,
        {"max_duration_s": "max_duration", "hold_s": "hold", "decay": "ensemble_decay",
         "state_envelope_ticks": "state_envelope"},
        ("first_seed", "control_hz"),
        {},
    ),
    "rollout (its corrections)": (
        CorrectionConfig,
        {"out": "corrections", "lead_in_s": "lead_in", "stall_s": "stall", "operator_max_s": "takeover_max"},
        ("progress_um", "state_z", "clipped_steps", "min_policy_s", "style", "hold_s"),
        {},
    ),
    "record": (
        SimRecordConfig,
        {"max_duration_s": "max_duration", "force_cue_n_per_un": "force_cue", "faults": "inject_fault"},
        ("hold_s",),
        {"faults": None},
    ),
    "select": (SelectConfig, {"tasks": "task", "max_duration_s": "max_duration", "decay": "ensemble_decay"}, (), {}),
    "train": (TrainOptions, {}, (), {}),
}  # fmt: skip


OWN_HELP = ("task", "tasks", "trials", "first_seed", "jpeg_quality", "preset", "faults")


@pytest.mark.parametrize("command", sorted(BOUND))
def test_a_commands_options_are_its_configs_fields_with_their_defaults(command: str) -> None:
    cls, renamed, skipped, converted = BOUND[command]
    options = _options(command.split()[0])
    documented = field_help(cls)
    for field in dataclasses.fields(cls):
        name = renamed.get(field.name, field.name)
        if field.name in skipped:  # (rollout's --first-seed is the command's own option)
            continue
        option = options[name]
        text = re.sub(r"([(;] ?)None: ", r"\1default: ", documented[field.name]) if field.default is None else None
        # the class's documentation, or (task, jpeg_quality, ...) the command's own sentence for it
        assert option.help in (documented[field.name], text) or field.name in OWN_HELP, name
        if field.name in converted:
            assert option.default == converted[field.name], name
        elif isinstance(field.default, tuple):
            assert option.multiple and option.default == (list(field.default) or None), name
        elif field.name != "jpeg_quality":  # 0 on the command line is None (uncompressed) in the config
            assert option.default == field.default, name


def test_a_value_the_config_refuses_is_one_line_with_exit_2(tmp_path: Path) -> None:
    result = runner.invoke(app, ["build-dataset", str(tmp_path), "--out", str(tmp_path / "DS"), "--gop", "0"])
    assert result.exit_code == 2 and "--gop must be in 1..300 frames, got 0" in result.output
    assert not (tmp_path / "DS").exists()


class _Mode(enum.StrEnum):
    fast = "fast"
    slow = "slow"


@dataclasses.dataclass(frozen=True)
class _Demo:
    """A demo.

    Args:
        speed: How fast, mm/s.
        names: Who, repeatable.
        limit: A cap, or none.
        quiet: Say nothing.
        mode: How (None: the usual way).
    """

    speed: float = 1.5
    names: tuple[str, ...] = ()
    limit: int | None = None
    quiet: bool = False
    mode: _Mode | None = None

    def __post_init__(self) -> None:
        if self.speed <= 0:
            raise ValueError("speed must be > 0")


def test_the_command_gets_the_config_built_from_its_options() -> None:
    seen = []
    demo = typer.Typer()

    @demo.command()
    @config_options(_Demo)
    def run(where: str, config: _Demo, loud: bool = False) -> None:
        seen.append((where, config, loud))

    result = runner.invoke(demo, ["here", "--speed", "2", "--names", "a", "--names", "b", "--quiet", "--loud"])
    assert result.exit_code == 0, result.output
    assert seen == [("here", _Demo(speed=2.0, names=("a", "b"), limit=None, quiet=True), True)]
    assert runner.invoke(demo, ["there"]).exit_code == 0 and seen[-1][1] == _Demo()
    assert runner.invoke(demo, ["x", "--mode", "slow"]).exit_code == 0 and seen[-1][1].mode is _Mode.slow
    refused = runner.invoke(demo, ["x", "--mode", "sideways"])
    assert refused.exit_code == 2 and "'sideways' is not one of 'fast'," in refused.output, refused.output
    mode = next(p for p in typer.main.get_command(demo).params if p.name == "mode")
    assert mode.help == "How (default: the usual way)."  # "None:" in the class is the command line's default


def test_an_undocumented_field_or_a_clash_is_refused_when_the_command_is_made() -> None:
    @dataclasses.dataclass
    class Undocumented:
        x: int = 0

    with pytest.raises(TypeError, match="not documented under Args"):
        config_options(Undocumented)
    with pytest.raises(TypeError, match="declares \\['speed'\\] itself"):

        @config_options(_Demo)
        def clash(config: _Demo, speed: float = 1.0) -> None: ...

    with pytest.raises(TypeError, match="has no option field"):
        config_options(_Demo, names={"sped": "s"})


def test_a_subclass_gets_its_bases_field_help_and_its_own_text_first() -> None:
    @dataclasses.dataclass(frozen=True)
    class Faster(_Demo):
        """Faster.

        Args:
            speed: How fast, faster.
            burst: Extra.
        """

        speed: float = 3.0
        burst: int = 0

    documented = field_help(Faster)
    assert documented["speed"] == "How fast, faster." and documented["burst"] == "Extra."
    assert documented["limit"] == field_help(_Demo)["limit"]  # from the base's Args:
    config_options(Faster)  # every field documented, its own or its base's

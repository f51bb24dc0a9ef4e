"""Options bound from the config dataclasses (cli/config_options.py): one definition of each option."""

import dataclasses
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from cli.config_options import config_options, field_help
from cli.main import app
from magvla_data.dataset.config import BuildConfig

runner = CliRunner()


def _options(command_name: str) -> dict:
    group = typer.main.get_command(app)
    command = group.commands[command_name]  # type: ignore[attr-defined]
    return {p.name: p for p in command.params if p.param_type_name == "option"}


def test_build_datasets_options_are_build_configs_fields_with_its_defaults_and_help() -> None:
    options = _options("build-dataset")
    documented = field_help(BuildConfig)
    renamed = {"ratio": "split", "select": "episodes"}
    for field in dataclasses.fields(BuildConfig):
        if field.name in ("fps", "tolerance_s"):
            assert field.name not in options
            continue
        option = options[renamed.get(field.name, field.name)]
        assert option.help == documented[field.name], field.name
        if field.name == "ratio":
            assert option.default == "60:9:6"
        elif isinstance(field.default, tuple):
            assert option.multiple and option.default is None
        else:
            assert option.default == field.default, field.name


def test_a_value_the_config_refuses_is_one_line_with_exit_2(tmp_path: Path) -> None:
    result = runner.invoke(app, ["build-dataset", str(tmp_path), "--out", str(tmp_path / "DS"), "--gop", "0"])
    assert result.exit_code == 2 and "--gop must be in 1..300 frames, got 0" in result.output
    assert not (tmp_path / "DS").exists()


@dataclasses.dataclass(frozen=True)
class _Demo:
    """A demo.

    Args:
        speed: How fast, mm/s.
        names: Who, repeatable.
        limit: A cap, or none.
        quiet: Say nothing.
    """

    speed: float = 1.5
    names: tuple[str, ...] = ()
    limit: int | None = None
    quiet: bool = False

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

"""Command-line options bound field by field from a config dataclass: one definition of each option's name, type,
default, help and check.

    @user_errors
    @config_options(BuildConfig, names={"ratio": "split"}, convert={"ratio": (str, "60:9:6", parse_ratio)})
    def build(raw: ..., out: ..., config: BuildConfig, as_json: ... = False) -> None: ...

Each field becomes ``--kebab-name`` (``names`` renames one), with the field's default and the help its class
documents under ``Args:`` (``help`` overrides or adds a sentence). ``bool`` fields are flags, ``tuple[str, ...]``
fields repeatable options, enum fields choices, ``X | None`` optional values; ``convert`` gives a field another
command-line type (the type, its default, and the function from it to the field's value). The command gets
``config`` (``param`` renames it): the class built from the options, so its ``__post_init__`` is the one check of
every value (a ``ConfigError``: one line, exit 2).
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import inspect
import re
import types
import typing
from collections.abc import Callable
from typing import Annotated, Any

import typer


def field_help(cls: type) -> dict[str, str]:
    """The ``Args:`` sections of ``cls``'s docstring and its bases': field name -> its text (continuation lines
    joined; a class's own text of a field before a base's)."""
    out: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        out |= _args_section(klass.__dict__.get("__doc__") or "")
    return out


def _args_section(docstring: str) -> dict[str, str]:
    doc = inspect.cleandoc(docstring)
    _, _, args = doc.partition("Args:\n")
    out: dict[str, str] = {}
    name = None
    for line in args.splitlines():
        if line and not line.startswith(" "):  # the next section
            break
        match = re.match(r"^ {4}(\w+): (.*)$", line)
        if match:
            name = match.group(1)
            out[name] = match.group(2).strip()
        elif name is not None and line.strip():
            out[name] += " " + line.strip()
    return out


def field_default(f: dataclasses.Field[Any]) -> Any:
    """A dataclass field's default value (its ``default``, or what its ``default_factory`` makes)."""
    return f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc,operator]


def _option_type(annotation: Any, default: Any) -> tuple[Any, Any, Callable[[Any], Any]]:
    """The command-line type and default of a field's type and default, and the function from an option's value to
    the field's."""
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin is tuple and len(args) == 2 and args[1] is Ellipsis:  # tuple[str, ...]: a repeatable option
        return list[args[0]] | None, list(default) or None, lambda v: tuple(v or ())  # type: ignore[valid-type]
    if origin in (types.UnionType, typing.Union) and type(None) in args:
        return annotation, default, lambda v: v
    if annotation in (int, float, str, bool) or (isinstance(annotation, type) and issubclass(annotation, enum.Enum)):
        return annotation, default, lambda v: v
    raise TypeError(f"no command-line type for a field of type {annotation!r}: give it a convert entry")


def config_options(
    cls: type,
    *,
    names: dict[str, str] | None = None,
    convert: dict[str, tuple[Any, Any, Callable[[Any], Any]]] | None = None,
    help: dict[str, str] | None = None,  # noqa: A002  (the option's help, as typer calls it)
    skip: tuple[str, ...] = (),
    param: str = "config",
) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Give a command one option per field of dataclass ``cls`` (but ``skip``) and call it with ``param=cls(...)``."""
    names, convert, help = names or {}, convert or {}, help or {}
    documented = field_help(cls)
    hints = typing.get_type_hints(cls)
    fields = [f for f in dataclasses.fields(cls) if f.init and f.name not in skip]
    unknown = (set(names) | set(convert) | set(help)) - {f.name for f in fields}
    if unknown:
        raise TypeError(f"{cls.__name__} has no option field {sorted(unknown)}")
    options: list[inspect.Parameter] = []
    to_field: dict[str, tuple[str, Callable[[Any], Any]]] = {}
    for f in fields:
        if f.name in convert:
            kind, default, to_value = convert[f.name]
        else:
            value = field_default(f)
            kind, default, to_value = _option_type(hints[f.name], value)
        text = help.get(f.name) or documented.get(f.name)
        if text is None:
            raise TypeError(f"{cls.__name__}.{f.name} is not documented under Args: (its option needs a help)")
        if default is None:  # "(None: the preset's)" in a dataclass is "(default: the preset's)" on a command line
            text = re.sub(r"([(;] ?)None: ", r"\1default: ", text)
        flag = "--" + names.get(f.name, f.name).replace("_", "-")
        option = typer.Option(flag, help=text, show_default=kind is not bool or bool(default))
        py_name = names.get(f.name, f.name)
        options.append(inspect.Parameter(py_name, inspect.Parameter.KEYWORD_ONLY, default=default,
                                         annotation=Annotated[kind, option]))  # fmt: skip
        to_field[py_name] = (f.name, to_value)

    def bind(command: Callable[..., Any]) -> Callable[..., Any]:
        signature = inspect.signature(command)
        own = [p for p in signature.parameters.values() if p.name != param]
        if len(own) == len(signature.parameters):
            raise TypeError(f"{command.__name__} takes no {param!r} parameter for its {cls.__name__}")
        clash = {p.name for p in own} & set(to_field)
        if clash:
            raise TypeError(f"{command.__name__} declares {sorted(clash)} itself and from {cls.__name__}")
        hints_own = typing.get_type_hints(command, include_extras=True)

        @functools.wraps(command)
        def run(*args: Any, **kwargs: Any) -> Any:
            values = {to_field[k][0]: to_field[k][1](kwargs.pop(k)) for k in list(kwargs) if k in to_field}
            return command(*args, **kwargs, **{param: cls(**values)})

        keyword = [p.replace(kind=inspect.Parameter.KEYWORD_ONLY) for p in own if p.default is not p.empty]
        positional = [p for p in own if p.default is p.empty]
        run.__signature__ = signature.replace(parameters=[*positional, *options, *keyword])  # type: ignore[attr-defined]
        run.__annotations__ = {
            **{p.name: hints_own.get(p.name, p.annotation) for p in own},
            **{p.name: p.annotation for p in options},
        }
        return run

    return bind

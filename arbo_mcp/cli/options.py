"""Click options made from a model's fields (arbo_mcp/host/model_options.py says how a field is an
option): the flag from its key, the help from its description, its default shown, the choices of a
`Literal`, the range of a bounded number, a list as a repeated option, a bool as a switch.

The command receives the options given on its command line as one mapping of key to value (`given`),
never the defaults: the model fills those in, so each is written once, in the model.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import click
from click.core import ParameterSource
from pydantic import BaseModel

from arbo_mcp.host.model_options import OptionField, option_fields

__all__ = ["model_options"]


def model_options(model: type[BaseModel], dest: str) -> Callable[[Callable], Callable]:
    """Add one option per field of `model` to a click command, in the model's order; the command gets
    `dest`: {key: value} of the options given (a repeated option as a list)."""
    fields = option_fields(model)

    def decorate(command: Callable) -> Callable:
        @functools.wraps(command)
        def collect(*args: Any, **kwargs: Any) -> Any:
            ctx = click.get_current_context()
            given = {}
            for key, field in fields.items():
                value = kwargs.pop(key)
                if ctx.get_parameter_source(key) is not ParameterSource.DEFAULT:
                    given[key] = list(value) if field.repeated else value
            return command(*args, **{dest: given}, **kwargs)

        for field in reversed(fields.values()):  # click lists options in the reverse of decoration
            collect = click.option(field.flag, field.key, **_settings(field))(collect)
        return collect

    return decorate


def _settings(field: OptionField) -> dict[str, Any]:
    settings: dict[str, Any] = {"help": _help(field)}
    if field.option.metavar:
        settings["metavar"] = field.option.metavar
    if field.switch:
        return settings | {"is_flag": True}
    settings["type"] = _type(field)
    if field.repeated:
        settings["multiple"] = True
    elif field.default is not None:
        settings |= {"default": field.default, "show_default": True}
    return settings


def _help(field: OptionField) -> str:
    if field.option.computed_default is None:
        return field.help
    return f"{field.help.rstrip('.')} [default: {field.option.computed_default}]."


def _type(field: OptionField) -> click.ParamType:
    if field.choices:
        return click.Choice([str(c) for c in field.choices])
    kind = field.annotation
    if field.repeated:
        kind = kind.__args__[0]
    bounds = field.bounds
    if kind in (int, float) and bounds:
        ranged = click.IntRange if kind is int else click.FloatRange
        return ranged(
            min=bounds.get("ge", bounds.get("gt")),
            max=bounds.get("le", bounds.get("lt")),
            min_open="gt" in bounds,
            max_open="lt" in bounds,
        )
    return {int: click.INT, float: click.FLOAT}.get(kind, click.STRING)

"""A frozen model's fields as options: their flat keys, their flags, the argv that sets them, and the
sentences that say what is wrong with a value.

Every field of a model is an option under a *key*: the field's name, or the one an `Option` marker gives
it (the field `agent_args` is the key `agent_arg`, set once per value). Its flag is `--` and the key
with dashes (`n_max`: `--n-max`). A field that holds a model (the schedule) is flattened: each of its
fields is an option of its own (`schedule.n0`: `n0`, and `schedule.kind` renamed `schedule`). So one
model is, at once:

    `arbo run --n-max 2 --n0 3`  ─click (arbo_mcp/cli/options.py)─▶ {"n_max": 2, "n0": 3}
    [arms.a] n_max = 2, n0 = 3   ─the experiment spec──────────────▶ {"n_max": 2, "n0": 3}
                 {"n_max": 2, "n0": 3} ─check()─▶ the model {n_max: 2, schedule: {n0: 3}}, or sentences
                                       ─argv()──▶ ["--n-max", "2", "--n0", "3"] (a child `arbo run`)

The field's docstring is its description, which is its `--help` text; its default
is the one default; its type says what is allowed (a `Literal` is a choice, a bound a range, a list a
repeated option, a bool a switch). A default that a validator computes from other fields is declared
with `Option(computed_default=...)`, which --help shows. Pure: pydantic and the standard library only.
"""

from __future__ import annotations

import functools
import math
import types
import typing
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import Any, Literal

import annotated_types
from pydantic import BaseModel, ValidationError, ValidationInfo
from pydantic.fields import FieldInfo

__all__ = [
    "NAMING",
    "Option",
    "OptionField",
    "OptionsError",
    "argv",
    "check",
    "describe",
    "flag_of",
    "nest",
    "option_fields",
    "spelt",
]

NAMING = "option_name"
"""The validation-context key of the function that spells a key in a message (see `spelt`)."""


@dataclass(frozen=True)
class Option:
    """How a field is spelt as an option, where its name, type and default do not say it."""

    key: str | None = None
    """The option's key when it is not the field's name."""
    metavar: str | None = None
    """The word --help shows for the value (NAME, ARG)."""
    computed_default: str | None = None
    """What the field becomes when left unset, computed by a validator from other fields (--help)."""
    keys: tuple[tuple[str, str], ...] = ()
    """For a field that holds a model: (field, key) for those of its fields whose key is not their name."""


@dataclass(frozen=True)
class OptionField:
    """One option: its key, where it sits in the model, and what the field says of it."""

    key: str
    path: tuple[str, ...]
    """The field names from the model down to this field: ("schedule", "n0")."""
    info: FieldInfo
    option: Option

    @property
    def flag(self) -> str:
        return flag_of(self.key)

    @property
    def help(self) -> str:
        return " ".join((self.info.description or "").split())

    @property
    def summary(self) -> str:
        """The description's first clause, to name the option inside a sentence."""
        text = self.help
        for stop in (": ", "; ", ", ", ". ", " ("):
            text = text.split(stop, 1)[0]
        words = text.rstrip(".").split(" ")
        # "Registered task id" reads "registered task id" inside a sentence; "Chat Completions", "N_max" stay.
        if not any(c.isupper() for c in words[0][1:]) and not (len(words) > 1 and words[1][:1].isupper()):
            words[0] = words[0].lower()
        return " ".join(words)

    @property
    def annotation(self) -> Any:
        return _without_none(self.info.annotation)

    @property
    def repeated(self) -> bool:
        return typing.get_origin(self.annotation) is list

    @property
    def switch(self) -> bool:
        return self.annotation is bool

    @property
    def choices(self) -> tuple[Any, ...]:
        return typing.get_args(self.annotation) if typing.get_origin(self.annotation) is Literal else ()

    @property
    def default(self) -> Any:
        """The field's default, None where it has none (or a validator computes it)."""
        return None if self.info.is_required() else self.info.get_default(call_default_factory=True)

    @property
    def bounds(self) -> dict[str, Any]:
        """The field's bounds by name (`ge`, `gt`, `le`, `lt`), for the command line's ranges."""
        found: dict[str, Any] = {}
        for meta in self.info.metadata:
            for name in ("ge", "gt", "le", "lt"):
                if isinstance(meta, annotated_types.BaseMetadata) and getattr(meta, name, None) is not None:
                    found[name] = getattr(meta, name)
        return found


def flag_of(key: str) -> str:
    return "--" + key.replace("_", "-")


@functools.cache
def option_fields(model: type[BaseModel]) -> dict[str, OptionField]:
    """Every option of `model` by key, in the model's field order (nested models flattened in place)."""
    return {field.key: field for field in _walk(model, (), {})}


def _walk(model: type[BaseModel], path: tuple[str, ...], renamed: Mapping[str, str]) -> Iterator[OptionField]:
    for name, info in model.model_fields.items():
        option = next((m for m in info.metadata if isinstance(m, Option)), Option())
        inner = _without_none(info.annotation)
        if isinstance(inner, type) and issubclass(inner, BaseModel):
            yield from _walk(inner, (*path, name), dict(option.keys))
            continue
        yield OptionField(option.key or renamed.get(name, name), (*path, name), info, option)


def _without_none(annotation: Any) -> Any:
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    if typing.get_origin(annotation) in (typing.Union, types.UnionType) and len(args) == 1:
        return args[0]
    return annotation


def nest(model: type[BaseModel], values: Mapping[str, Any]) -> dict[str, Any]:
    """The model's input for options given by key (a key that is no option of `model` is a KeyError)."""
    fields = option_fields(model)
    data: dict[str, Any] = {}
    for key, value in values.items():
        *outer, last = fields[key].path
        target = data
        for name in outer:
            target = target.setdefault(name, {})
        target[last] = value
    return data


def argv(model: type[BaseModel], values: Mapping[str, Any]) -> list[str]:
    """The command-line arguments that give these options, in the order given: a switch is its flag (or
    nothing), a list repeats the flag once per value, anything else is the flag and its text."""
    fields = option_fields(model)
    words: list[str] = []
    for key, value in values.items():
        field = fields[key]
        if field.switch:
            words += [field.flag] if value else []
        elif field.repeated:
            words += [word for item in value for word in (field.flag, _text(item))]
        else:
            words += [field.flag, _text(value)]
    return words


def _text(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


class OptionsError(ValueError):
    """Options the model refuses; the message is one sentence per problem, naming the option."""

    def __init__(self, problems: list[str]):
        super().__init__(" ".join(problems))
        self.problems = problems


Model = typing.TypeVar("Model", bound=BaseModel)


def check(
    model: type[Model],
    values: Mapping[str, Any],
    *,
    name: Callable[[str], str] = flag_of,
    strict: bool = False,
) -> Model:
    """`model` from options given by key, or OptionsError saying what is wrong with each, each key
    spelt by `name` (a flag by default; an experiment spec spells its keys as keys). `strict` takes
    values as they are typed (a TOML file's), never converting a string or a bool into a number."""
    try:
        return model.model_validate(nest(model, values), strict=strict, context={NAMING: name})
    except ValidationError as error:
        raise OptionsError(describe(model, error, name)) from None


def spelt(info: ValidationInfo, key: str) -> str:
    """How a model validator names the option `key` in its message: as the caller of `check` spells
    keys, and as a flag when the model is validated some other way (`RunConfig(...)`, run.toml)."""
    name = (info.context or {}).get(NAMING)
    return name(key) if callable(name) else flag_of(key)


def describe(model: type[BaseModel], error: ValidationError, name: Callable[[str], str]) -> list[str]:
    """pydantic's errors as sentences: one per option, naming it, what it must be and what came."""
    by_path = {field.path: field for field in option_fields(model).values()}
    sentences: dict[str, str] = {}
    for item in error.errors(include_url=False):
        loc = tuple(item["loc"])
        field = next((by_path[loc[:n]] for n in range(len(loc), 0, -1) if loc[:n] in by_path), None)
        if field is None:
            sentences.setdefault(repr(loc), _whole(item))
            continue
        if item["type"] == "missing" and field.option.computed_default is not None:
            continue  # computed from options that are themselves wrong: their sentences say so
        sentences.setdefault(field.key, _sentence(name(field.key), field, item, len(loc) > len(field.path)))
    return list(sentences.values()) or [str(error)]


def _whole(item: dict[str, Any]) -> str:
    """A model validator's own message (it names its options itself), or an unknown option."""
    if item["type"] == "extra_forbidden":
        return f"there is no option {item['loc'][-1]!r}."
    error = (item.get("ctx") or {}).get("error")
    text = str(error) if error is not None else item["msg"]
    return text if text.endswith(".") else f"{text}."


def _sentence(what: str, field: OptionField, item: dict[str, Any], inside: bool) -> str:
    kind, ctx, got = item["type"], item.get("ctx") or {}, _short(item.get("input"))
    about = f" ({field.summary})" if field.summary else ""
    if kind == "missing":
        return f"{what} is not set{about}."
    if kind == "value_error":
        return _whole(item)
    if field.choices:
        listed = ", ".join(repr(c) for c in field.choices)
        return f"{what} must be one of {listed}; got {got}."
    bounds = {
        "greater_than_equal": f"at least {_number(ctx.get('ge'))}",
        "greater_than": f"more than {_number(ctx.get('gt'))}",
        "less_than_equal": f"at most {_number(ctx.get('le'))}",
        "less_than": f"less than {_number(ctx.get('lt'))}",
        "finite_number": "a finite number",
        "string_pattern_mismatch": f"a name matching {ctx.get('pattern')}",
    }
    if kind in bounds:
        return f"{what} must be {bounds[kind]}{about}; got {got}."
    if inside:
        return f"every item of {what} must be {_expected(typing.get_args(field.annotation)[0])}; got {got}."
    return f"{what} must be {_expected(field.annotation)}{about}; got {got}."


def _expected(annotation: Any) -> str:
    if typing.get_origin(annotation) is list:
        return f"a list of {_expected(typing.get_args(annotation)[0]).removeprefix('a ')}s"
    return {int: "a whole number", float: "a number", str: "a string", bool: "true or false"}.get(
        annotation, f"a {getattr(annotation, '__name__', annotation)}"
    )


def _number(value: object) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def _short(value: object) -> str:
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."

"""Settings declared once, on the fields of a config dataclass: help text, bounds, command-line flag and
form field.

The config checks its values against the bounds when it is built (`check_settings` in `__post_init__`),
the command line's arguments are added from the fields (`add_arguments`) and the Train tab's form reads
them (`form_items`), so the three can never disagree. Torch-free: the command line and the app show the
settings without loading it.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import numbers
import typing
from collections.abc import Mapping
from typing import Any

from hulc2_app.errors import Hulc2Error


class ConfigError(Hulc2Error, ValueError):
    """A setting outside its range; the message names the setting and the range it must be in."""

    def __init__(self, message: str, setting: str | None = None) -> None:
        super().__init__(message)
        self.setting = setting  # the field's name, so a front end can say which of its controls it is


@dataclasses.dataclass(frozen=True)
class FormField:
    """How the Train tab shows a setting: a dropdown of `choices`, else a slider or a number box."""

    label: str
    low: float | None = None
    high: float | None = None
    step: float | None = None
    choices: tuple = ()
    slider: bool = False
    initial: Any = None  # the form's starting value where it differs from the default (it says why)
    none_shown_as: Any = None  # how the form shows an optional setting's None (e.g. 0: no limit)


@dataclasses.dataclass(frozen=True)
class Setting:
    """A field's help text, the values it accepts, its flag (`--<flag>`, none: not on the command line) and
    its form field (none: not in the Train tab)."""

    help: str
    flag: str | None = None
    low: float | None = None
    high: float | None = None
    low_open: bool = False  # low itself is not allowed
    high_open: bool = False
    multiple_of: int | None = None
    choices: tuple = ()
    optional: bool = False  # None is allowed too (and is the default)
    form: FormField | None = None

    def describe(self, whole: bool) -> str:
        """The accepted values in words: "in (0, 1]", "at least 1", "one of pixel, reference"."""
        if self.choices:
            return "one of " + ", ".join(map(str, self.choices))
        what = f"a multiple of {self.multiple_of} " if self.multiple_of else ("a whole number " if whole
                                                                          else "a finite number ")
        if self.low is not None and self.high is not None:
            if whole and not (self.low_open or self.high_open):
                return f"{what}in {self.low}..{self.high}"
            return f"{what}in {'(' if self.low_open else '['}{self.low}, {self.high}{')' if self.high_open else ']'}"
        if self.low is not None:
            return what + (f"above {self.low}" if self.low_open else f"at least {self.low}")
        if self.high is not None:
            return what + (f"below {self.high}" if self.high_open else f"at most {self.high}")
        return what.strip()

    def accepts(self, value: Any, whole: bool) -> bool:
        if value is None:
            return self.optional
        if self.choices:
            return value in self.choices
        if isinstance(value, bool) or not isinstance(value, numbers.Integral if whole else numbers.Real):
            return False
        return (math.isfinite(value)  # NaN and infinity fail every bound
                and (self.low is None or (value > self.low if self.low_open else value >= self.low))
                and (self.high is None or (value < self.high if self.high_open else value <= self.high))
                and (self.multiple_of is None or value % self.multiple_of == 0))


def setting(default: Any, help: str, **limits: Any) -> Any:
    """A dataclass field with this default and a Setting (help, bounds, flag, form) as its metadata."""
    if limits.get("optional") and default is not None:
        raise TypeError("an optional setting's default is None: the command line has no way to say None")
    return dataclasses.field(default=default, metadata={"setting": Setting(help, **limits)})


@dataclasses.dataclass(frozen=True)
class SettingField:
    """One setting of a config class: its field name, value type (int, float or str), default and Setting."""

    name: str
    type: type
    default: Any
    setting: Setting

    @property
    def words(self) -> str:
        return self.name.replace("_", " ")


def settings_of(*classes: type) -> list[SettingField]:
    """The fields that carry a Setting, class by class in field order."""
    out = []
    for cls in classes:
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            if "setting" in f.metadata:
                kind = next(t for t in typing.get_args(hints[f.name]) or (hints[f.name],) if t is not type(None))
                out.append(SettingField(f.name, kind, f.default, f.metadata["setting"]))
    return out


def check_settings(config: Any) -> None:
    """ConfigError for the first setting of this dataclass instance outside its range (call it in __post_init__)."""
    for s in settings_of(type(config)):
        value = getattr(config, s.name)
        whole = s.type is int
        if not s.setting.accepts(value, whole):
            raise ConfigError(f"{s.words} must be {s.setting.describe(whole)}, not {value!r}", s.name)


def add_arguments(parser: argparse.ArgumentParser, *classes: type) -> None:
    """A `--<flag>` argument for every setting of these classes that has a flag; its dest is the field's name."""
    for s in settings_of(*classes):
        if s.setting.flag is None:
            continue
        if s.setting.choices:  # argparse shows and checks them
            shape = {"choices": s.setting.choices, "help": s.setting.help}
        else:
            shape = {"metavar": s.setting.flag.upper().replace("-", "_"),
                     "help": f"{s.setting.help} ({s.setting.describe(s.type is int)})"}
        parser.add_argument(f"--{s.setting.flag}", dest=s.name, type=s.type, default=s.default, **shape)


def on_command_line(error: ConfigError, *classes: type) -> str:
    """The error as a command-line user reads it: prefixed by the flag that sets that setting."""
    flags = {s.name: s.setting.flag for s in settings_of(*classes)}
    flag = flags.get(error.setting or "")
    return f"--{flag}: {error}" if flag else str(error)


def values_from(arguments: argparse.Namespace, *classes: type) -> dict[str, Any]:
    """The settings of these classes that add_arguments put on the command line, by field name."""
    return {s.name: getattr(arguments, s.name) for s in settings_of(*classes) if s.setting.flag is not None}


def to_argv(values: Mapping[str, Any], *classes: type) -> list[str]:
    """The command-line arguments that give these settings (by field name); None leaves the default (None)."""
    flags = {s.name: s.setting.flag for s in settings_of(*classes)}
    unknown = [name for name in values if flags.get(name) is None]
    if unknown:
        raise ConfigError(f"no such setting on the command line: {', '.join(unknown)}")
    return [item for name, value in values.items() if value is not None for item in (f"--{flags[name]}", str(value))]


def split_values(values: Mapping[str, Any], *classes: type) -> list[dict[str, Any]]:
    """The settings by field name, parted by the class that has each field (one dict per class)."""
    parts: list[dict[str, Any]] = [{} for _ in classes]
    for name, value in values.items():
        owner = next((i for i, cls in enumerate(classes) if name in {f.name for f in dataclasses.fields(cls)}), None)
        if owner is None:
            raise ConfigError(f"no such setting: {name}")
        parts[owner][name] = value
    return parts


@dataclasses.dataclass(frozen=True)
class FormItem:
    """One setting as a form shows it: its field, its form field and the value it starts at (as shown)."""

    name: str
    type: type
    form: FormField
    initial: Any

    def parse(self, shown: Any) -> Any:
        """The setting's value for what the form shows (a dropdown's text, a number box's float)."""
        if self.form.none_shown_as is not None and shown == self.form.none_shown_as:
            return None
        return self.type(shown)


def form_items(*classes: type) -> list[FormItem]:
    """The settings of these classes that have a form field, with the value each starts at."""
    items = []
    for s in settings_of(*classes):
        form = s.setting.form
        if form is not None:
            initial = s.default if form.initial is None else form.initial
            items.append(FormItem(s.name, s.type, form, form.none_shown_as if initial is None else initial))
    return items

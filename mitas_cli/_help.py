"""Help text that reads like git's or ffmpeg's: ``PATH``, ``N``, ``PATH...``, no Python types.

Typer renders a parameter's type from its annotation (``<bool>``, ``<list[Path]>``, ``<int range>
[x>=1]``) and puts required arguments in braces on the usage line (``{paths}...``). The two
rendering hooks of ``typer.core`` are replaced here, once, before any help is printed:

* options show a metavar (``PATH``, ``N``, ``X``, ``TEXT``, choices as ``a|b``; ``PATH...`` for
  a list; nothing for a flag), or the metavar given in the command's ``typer.Option``;
* arguments are written ``PATH``/``PATH...`` in upper case, ``[PATH]`` when optional.

Range constraints stay enforced (with their own error message); they are not repeated in help.
"""

from __future__ import annotations

import typing
from pathlib import Path
from typing import Any

import typer.core as _core

_NAMES: dict[type, str] = {Path: "PATH", int: "N", float: "X", str: "TEXT"}


def _base(annotation: Any) -> Any:
    """The element type of ``list[T]``/``T | None``, else the annotation itself."""
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    if typing.get_origin(annotation) in (list, tuple) and args:
        return _base(args[0])
    if args and typing.get_origin(annotation) is not None and len(args) == 1:
        return _base(args[0])
    return annotation


def metavar(param: Any) -> str | None:
    """The conventional placeholder of one parameter (None for a flag)."""
    if getattr(param, "is_bool_flag", False):
        return None
    if param.metavar is not None:
        return str(param.metavar)
    desc = param.type_descriptor
    if desc.is_choice:
        return "|".join(str(getattr(c, "value", c)) for c in desc.choices or ())
    base = _base(desc.annotation)
    name = "PATH" if desc.is_path else _NAMES.get(base, "VALUE")
    return name


def _display_type(self: Any, ctx: Any) -> str | None:
    return metavar(self)


def _option_display_type_rich(self: Any, ctx: Any) -> str | None:
    value = metavar(self)
    if value is not None and (self.nargs != 1 or self.multiple):
        value += "..."
    return value


def _argument_display_type_rich(self: Any, ctx: Any) -> str | None:
    return None  # the argument's own column already shows PATH or PATH...


def _argument_display_name(self: Any) -> str:
    if self.metavar is not None:
        return str(self.metavar)
    return metavar(self) or str(self.name).upper()


def _argument_usage(self: Any) -> str:
    name = _argument_display_name(self)
    if self.nargs != 1:
        name += "..."
    return name if self.required else f"[{name}]"


def _no_range(self: Any) -> str | None:
    return None


def install() -> None:
    """Replace typer's type rendering by conventional metavars (idempotent)."""
    _core._TyperParameter.display_type = _display_type  # type: ignore[method-assign,assignment]
    _core.TyperOption.display_type_rich = _option_display_type_rich  # type: ignore[method-assign]
    _core.TyperArgument.display_type_rich = _argument_display_type_rich  # type: ignore[method-assign]
    _core.TyperArgument.display_name_raw = property(_argument_display_name)  # type: ignore[assignment,method-assign]
    _core.TyperArgument._usage_display_name = _argument_usage  # type: ignore[method-assign]
    _core.TyperArgument._get_number_range_help_str = _no_range  # type: ignore[method-assign]
    _core.TyperOption._get_number_range_help_str = _no_range  # type: ignore[method-assign]

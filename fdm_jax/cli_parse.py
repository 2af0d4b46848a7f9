"""The command line's parsing: tyro over a command's frozen dataclass, with one-line errors, help that says
each default once, output paths checked before any work, and --help read from a cache.

tyro's parse-error hook (`tyro._errors`) and its dataclass rule are private; they are used as tyro 1.0.17
(pinned in pyproject.toml) has them.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import io
import os
import shutil
import sys
import types
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Annotated

import tyro
from tyro import _errors
from tyro.constructors import ConstructorRegistry, PrimitiveConstructorSpec, PrimitiveTypeInfo, StructTypeInfo
from tyro.constructors._struct_spec_dataclass import dataclass_rule

from fdm_jax.io import output_kind, output_problem, write_bytes_atomic

HELP_CACHE = Path("~/.cache/fdm_jax/help").expanduser()


class UsageError(ValueError):
    """Arguments refused before any work: a bad flag or value, or an output path that cannot be written."""


REGISTRY = ConstructorRegistry()


@REGISTRY.primitive_rule
def _optional(info: PrimitiveTypeInfo):
    """`T | None` parses as T: None is what leaving the flag out means, not a value to type, so neither the
    metavar nor the choices show it (tyro's own rule shows `{None}|INT` and `{None,best,mean}`)."""
    if typing.get_origin(info.type) not in (typing.Union, types.UnionType):
        return None
    options = [option for option in typing.get_args(info.type) if option is not type(None)]
    if len(options) != 1:
        return None
    inner = ConstructorRegistry.get_primitive_spec(PrimitiveTypeInfo.make(options[0], info.markers))
    if not isinstance(inner, PrimitiveConstructorSpec):
        return None  # an optional struct: tyro's rules handle it
    return dataclasses.replace(inner, is_instance=lambda x: x is None or inner.is_instance(x),
                               str_from_instance=lambda x: [] if x is None else inner.str_from_instance(x))


@REGISTRY.struct_rule
def _unset_defaults(info: StructTypeInfo):
    """tyro ends the help of a flag that defaults to None with "(default: None)", after a docstring that says
    what leaving it out does ("(default: from --preset)"): say that once, or "(optional)" where it does not."""
    spec = dataclass_rule(info)
    if spec is None:
        return None
    return dataclasses.replace(spec, fields=tuple(_hint_unset(field) for field in spec.fields))


def _hint_unset(field):
    if field.default is not None:
        return field
    text = field.helptext() if callable(field.helptext) else field.helptext
    hint = "" if text and "default" in text else "(optional)"
    return dataclasses.replace(field, type=Annotated[field.type, tyro.conf.arg(help_behavior_hint=hint)])


def _value_given(argv: list[str], argument) -> str | None:
    """The last value argv gives the argument's flag (`--flag V` or `--flag=V`), None if it gives none."""
    flags = argument.lowered.name_or_flags
    for i in reversed(range(len(argv))):
        name, equals, value = argv[i].partition("=")
        if name in flags:
            return value if equals else (argv[i + 1] if i + 1 < len(argv) else None)
    return None


def _raise_one_line(argv: list[str]) -> Callable[[_errors.ParseErrorEvent], None]:
    """A tyro parse-error hook raising UsageError with one line that names the flag, the value and what it
    takes, where tyro prints a box of 5-14 lines; an event it does not know keeps tyro's box."""

    def hook(event: _errors.ParseErrorEvent) -> None:
        see_help = f"(see `{event.prog} --help`)"
        if isinstance(event, _errors.InvalidChoice):
            raise UsageError(f"invalid choice {event.value!r} for {event.argument.display_name()}; choose from "
                             f"{', '.join(event.choices)}")
        if isinstance(event, _errors.InstantiationFailure) and event.argument is None:
            raise UsageError(event.message)  # the dataclass refused the values it was built from
        if isinstance(event, (_errors.InstantiationFailure, _errors.BadValue)):
            value = _value_given(argv, event.argument)
            got = "nothing" if value is None else repr(value)
            raise UsageError(f"{event.argument.display_name()} takes {event.argument.lowered.metavar}, got {got}")
        if isinstance(event, _errors.MissingArgs):
            missing = ", ".join(context.arg.display_name() for context in event.missing_arguments)
            raise UsageError(f"missing {missing} {see_help}")
        if isinstance(event, _errors.UnrecognizedArgs):
            raise UsageError(f"unrecognized {' '.join(event.tokens)} {see_help}")

    return hook


def check_outputs(args) -> None:
    """Raises UsageError naming the flag of an output path (`fdm_jax.io.OutFile`, `OutDir`) that cannot be
    written, so that a command never fails at its end for want of a place to put its result."""
    hints = typing.get_type_hints(type(args), include_extras=True)
    for field in dataclasses.fields(args):
        kind, path = output_kind(hints[field.name]), getattr(args, field.name)
        if kind is not None and path is not None and (problem := output_problem(Path(path), kind)):
            raise UsageError(f"--{field.name.replace('_', '-')} {path} {problem}")


def parse(cls: type, argv: list[str], prog: str, description: str):
    """`cls` built from argv by tyro; raises UsageError for arguments it refuses."""
    with _errors.on_parse_error(_raise_one_line(argv)):
        args = tyro.cli(cls, args=argv, prog=prog, description=description, registry=REGISTRY)
    check_outputs(args)
    return args


class _StdoutLike(io.StringIO):
    """Collects text as sys.stdout would show it: tyro picks colours and box characters by the stream's
    isatty and encoding."""

    def __init__(self, like):
        super().__init__()
        self._like = like

    @property
    def encoding(self):
        return self._like.encoding

    def isatty(self) -> bool:
        return self._like.isatty()


def _help_key(command: str) -> str:
    """What a command's help text depends on: the package's sources, tyro, and how stdout shows it."""
    root = Path(__file__).parent
    sources = [(str(p.relative_to(root)), p.stat().st_mtime_ns, p.stat().st_size) for p in sorted(root.rglob("*.py"))]
    shown = (shutil.get_terminal_size().columns, sys.stdout.isatty(), os.environ.get("TERM"), sys.stdout.encoding)
    return hashlib.sha256(repr((command, tyro.__version__, sources, shown)).encode()).hexdigest()[:16]


def print_help(command: str, render: Callable[[], object]) -> None:
    """Prints a command's help, from HELP_CACHE where it was rendered for the same key: `render` (tyro
    printing the help) imports the command's module, and jax with it, seconds that a cached help skips."""
    path = HELP_CACHE / f"{command}-{_help_key(command)}.txt"
    try:
        text = path.read_text(encoding="utf-8")
    except OSError:
        capture = _StdoutLike(sys.stdout)
        with contextlib.redirect_stdout(capture), contextlib.suppress(SystemExit):
            render()
        text = capture.getvalue()
        with contextlib.suppress(OSError):  # no cache where the home directory is read-only
            for old in HELP_CACHE.glob(f"{command}-*.txt"):
                old.unlink()
            write_bytes_atomic(path, text.encode())
    sys.stdout.write(text)

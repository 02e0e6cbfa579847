"""Flags from config dataclasses: every field of a stage's config becomes ``--field-name`` with
its docstring as the help and its default as the only default; plus the argument types
the verbs share.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import math
import re
import textwrap
from typing import Any, Sequence

from sdfnet.errors import SdfnetError


class Parser(argparse.ArgumentParser):
    def error(self, message: str):  # one line, exit 2 (argparse prints usage too by default)
        self.exit(2, f"sdfnet: error: {message}\n")


def field_docs(cls) -> dict[str, str]:
    """The docstring under each field of a dataclass and of its dataclass bases (read from source)."""
    docs: dict[str, str] = {}
    for part in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(part):
            continue
        try:
            tree = ast.parse(textwrap.dedent(inspect.getsource(part)))
        except (OSError, TypeError):
            continue
        body = tree.body[0].body
        for a, b in zip(body, body[1:]):
            if isinstance(a, ast.AnnAssign) and isinstance(b, ast.Expr) and isinstance(b.value, ast.Constant):
                docs[a.target.id] = " ".join(str(b.value.value).split())
    return docs


def config_parts(cls) -> list[type]:
    """The dataclasses that declare ``cls``'s fields, in field order: ``cls`` alone, or the
    concerns it is composed of (``InferConfig``: fit, starts, pose, adaptation, compute)."""
    return [part for part in reversed(cls.__mro__)
            if dataclasses.is_dataclass(part) and part.__dict__.get("__annotations__")]


def tuple_of(kind):
    def parse(s: str):
        try:
            return tuple(kind(x) for x in s.split(",") if x.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected comma-separated {kind.__name__}s, got '{s}'") from None
    return parse


def show_default(value: Any) -> str:
    """A default as a user would type it: ``3`` not ``(3,)``, ``0.5,0.75`` not ``(0.5, 0.75)``."""
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, tuple):
        return ",".join(show_default(v) for v in value)
    if isinstance(value, float):
        return f"{value:g}"
    return str(value) if value != "" else "none"


def add_config_args(parser: argparse.ArgumentParser, cls, skip: Sequence[str] = (), group: str | None = None,
                    prefix: str = "") -> None:
    """Add ``--field-name`` for every field of dataclass ``cls`` (default None = keep the dataclass
    default); with ``prefix`` (e.g. ``encoder_``) ``--encoder-field-name``, read back by
    ``given_flags(cls, args, prefix=prefix)``."""
    docs = field_docs(cls)
    parts = config_parts(cls)
    groups = {}
    for part in parts:  # one --help section per concern, its docstring as the description
        g = (parser.add_argument_group(group or cls.__name__) if len(parts) == 1 else
             parser.add_argument_group(part.__name__, " ".join(part.__doc__.split())))
        groups.update(dict.fromkeys(part.__dict__["__annotations__"], g))
    for f in dataclasses.fields(cls):
        if f.name in skip or f.default is dataclasses.MISSING:
            continue
        g = groups[f.name]
        default = f.default
        dest = prefix + f.name
        flag = "--" + dest.replace("_", "-")
        choices = f.metadata.get("choices")
        rule = f" One of: {', '.join(map(str, choices))}." if choices and isinstance(default, str) else ""
        helptext = f"{docs.get(f.name, '')}{rule} (default: {show_default(default)})".replace("%", "%%")
        if isinstance(default, bool):
            g.add_argument(flag, dest=dest, action=argparse.BooleanOptionalAction, default=None, help=helptext)
        elif isinstance(default, tuple):
            kind = type(default[0]) if default else int
            g.add_argument(flag, dest=dest, type=tuple_of(kind), default=None, metavar="A,B,..", help=helptext)
        elif dataclasses.is_dataclass(default):
            continue
        else:
            g.add_argument(flag, dest=dest, type=type(default), default=None, help=helptext)


def given_flags(cls, args: argparse.Namespace, skip: Sequence[str] = (), prefix: str = "") -> dict[str, Any]:
    """The fields of ``cls`` the user set on the command line (as ``--PREFIX-field``)."""
    return {f.name: getattr(args, prefix + f.name) for f in dataclasses.fields(cls)
            if f.name not in skip and getattr(args, prefix + f.name, None) is not None}


def prefixed_config(cls, args: argparse.Namespace, prefix: str, base=None):
    """``base`` (or the defaults) with the ``--PREFIX-field`` flags the user gave; a bad value's
    error names the flag as given."""
    try:
        return dataclasses.replace(base if base is not None else cls(), **given_flags(cls, args, prefix=prefix))
    except SdfnetError as e:
        msg = str(e)
        if msg.startswith("--"):
            msg = "--" + prefix.replace("_", "-") + msg[2:]
        raise SdfnetError(msg) from None


def config_from_args(cls, args: argparse.Namespace, base=None, skip: Sequence[str] = ()):
    """``base`` (or the defaults) with every flag the user gave applied (and checked)."""
    base = base if base is not None else cls()
    return dataclasses.replace(base, **given_flags(cls, args, skip))


_NEGATIVE = re.compile(r"^-(\d|\.\d|inf|nan)", re.IGNORECASE)


def join_negative_values(argv: Sequence[str]) -> list[str]:
    """``--viewpoint -1.5,-1,-1.8`` -> ``--viewpoint=-1.5,-1,-1.8``: argparse takes a value that
    starts with ``-`` (and is not a plain number) for an option, so both spellings work."""
    out: list[str] = []
    for tok in argv:
        if out and out[-1].startswith("--") and "=" not in out[-1] and _NEGATIVE.match(tok):
            out[-1] = f"{out[-1]}={tok}"
        else:
            out.append(tok)
    return out


def bounded_int(lo: int, hi: int):
    def parse(s: str) -> int:
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got '{s}'") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"must be in [{lo}, {hi}], got {v}")
        return v
    return parse


def vec3(s: str):
    try:
        v = [float(x) for x in s.split(",")]
    except ValueError:
        v = []
    if len(v) != 3 or not all(math.isfinite(x) for x in v):
        raise argparse.ArgumentTypeError(f"expected three finite numbers X,Y,Z, got '{s}'")
    return v


def direction(s: str):
    v = vec3(s)
    if not any(v):
        raise argparse.ArgumentTypeError(f"expected a direction X,Y,Z (not all zero), got '{s}'")
    return v


def shard(s: str):
    try:
        i, n = (int(x) for x in s.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected I/N, got '{s}'") from None
    return i, n

"""A dataclass of arguments with a docstring per field is the whole command line.

``parse(cls, argv)`` builds an ``argparse`` parser from the fields of the dataclass ``cls``:
``field_name`` becomes ``--field-name``, the attribute docstring (the string literal right after
the field) is its help, the default is the field default. ``bool`` fields are flags with a
``--no-`` twin; ``tuple[str, ...]`` fields repeat (``--model width=32 --model depth=2``); a field's
``metadata={"aliases": (...)}`` adds alternative flags.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import textwrap
import typing
from typing import Any, TypeVar

T = TypeVar("T")


def field_docs(cls: type) -> dict[str, str]:
    """Attribute docstrings of a dataclass, ``{field: text}`` (read from its source)."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError):
        return {}
    docs: dict[str, str] = {}
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    for node, nxt in zip(body, body[1:], strict=False):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(nxt, ast.Expr)
            and isinstance(nxt.value, ast.Constant)
            and isinstance(nxt.value.value, str)
        ):
            docs[node.target.id] = " ".join(nxt.value.value.split())
    return docs


def build_parser(cls: type, *, prog: str | None = None) -> argparse.ArgumentParser:
    """An ``argparse`` parser for the dataclass ``cls`` (see the module docstring)."""
    parser = argparse.ArgumentParser(
        prog=prog,
        description=(inspect.getdoc(cls) or "").split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    docs = field_docs(cls)
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        flags = ["--" + f.name.replace("_", "-"), *f.metadata.get("aliases", ())]
        hint = hints[f.name]
        help_text = docs.get(f.name, "").replace("%", "%%")
        required = f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING
        default = None if required else (
            f.default if f.default is not dataclasses.MISSING else f.default_factory()
        )
        if hint is bool:
            parser.add_argument(
                *flags, action=argparse.BooleanOptionalAction, default=default, help=help_text
            )
            continue
        origin, args = typing.get_origin(hint), typing.get_args(hint)
        if origin is tuple:
            elem = args[0]
            parser.add_argument(
                *flags, type=elem, action="append", default=None, dest=f.name,
                help=f"{help_text} (repeatable; default {list(default or ())})",
            )
            continue
        if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
            elem = next(a for a in args if a is not type(None))
        else:
            elem = hint
        parser.add_argument(*flags, type=elem, default=default, required=required, dest=f.name,
                            help=help_text)
    return parser


def parse(cls: type[T], argv: list[str] | None = None, *, prog: str | None = None) -> T:
    """Parse ``argv`` into an instance of dataclass ``cls`` (its ``__post_init__`` validates)."""
    parser = build_parser(cls, prog=prog)
    ns = vars(parser.parse_args(argv))
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        value = ns[f.name]
        if value is None and typing.get_origin(typing.get_type_hints(cls)[f.name]) is tuple:
            continue  # keep the field default
        kwargs[f.name] = tuple(value) if isinstance(value, list) else value
    try:
        return cls(**kwargs)
    except ValueError as e:  # a bad value: exit at once (status 2) with the reason
        parser.error(str(e))
        raise  # unreachable: parser.error exits

"""CLI options made from config dataclasses: one ``--option`` per field, its help the
field's docstring (:func:`ohil.config.field_docs`), so a setting is explained once.

>>> @train_app.command("daml")
... @config_options(DAMLConfig, ("alpha", "first_order"), flags={"first_order": "--first-order/--second-order"})
... def train_daml(data: Path, overrides: dict) -> None: ...

The command is called with ``overrides``: each field's value, or None where the option was
not given (the preset's value stands).
"""

from __future__ import annotations

import functools
import inspect
import re
import types
import typing
from collections.abc import Callable
from typing import Annotated, Any, Optional

import typer

from ohil.config import field_docs


def fail(message: str) -> typing.NoReturn:
    """A user's mistake: one red line, exit status 2."""
    typer.secho(f"error: {message}", err=True, fg="red")
    raise typer.Exit(2)


def _plain(doc: str) -> str:
    """A docstring as one line of help text (no reST markup)."""
    text = " ".join(doc.split())
    text = re.sub(r":\w+:`~?([^`]+)`", r"\1", text)
    return text.replace("``", "")


def _option_type(hint: Any) -> tuple[type, bool]:
    """The CLI type of a field's type hint, and whether it is a tuple of ints (given as 1,2,3)."""
    args = [a for a in typing.get_args(hint) if a is not type(None)] if _is_union(hint) else [hint]
    (inner,) = args
    if typing.get_origin(inner) is tuple:
        return str, True
    if inner not in (int, float, str, bool):
        raise TypeError(f"no CLI option type for {hint!r}")
    return inner, False


def _is_union(hint: Any) -> bool:
    return typing.get_origin(hint) in (typing.Union, types.UnionType)


def parse_int_list(text: str | None, option: str) -> tuple[int, ...] | None:
    """``"2,2,1"`` -> ``(2, 2, 1)`` (None stays None); one line naming ``option`` otherwise."""
    if text is None:
        return None
    try:
        values = tuple(int(v) for v in text.split(",") if v.strip())
    except ValueError:
        values = ()
    if not values:
        fail(f"{option} takes comma-separated integers such as 2,2,1,1, got {text!r}")
    return values


def config_options(
    cls: type, fields: tuple[str, ...], flags: dict[str, str] | None = None
) -> Callable[[Callable], Callable]:
    """Give a typer command one option per field of ``cls`` in ``fields``, passed to it as
    the ``overrides`` dict. Boolean fields are ``--name/--no-name`` unless ``flags`` spells
    them; tuple fields are comma-separated integers."""
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    flags = flags or {}
    made = []
    tuples = set()
    for name in fields:
        kind, is_tuple = _option_type(hints[name])
        if is_tuple:
            tuples.add(name)
        decls = [flags[name]] if name in flags else []
        if kind is bool and not decls:
            dashed = name.replace("_", "-")
            decls = [f"--{dashed}/--no-{dashed}"]
        suffix = " Comma-separated." if is_tuple else ""
        help_text = f"{_plain(docs[name])}{suffix} Default: the preset's."
        annotation = Annotated[Optional[kind], typer.Option(*decls, help=help_text)]
        made.append(inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=None, annotation=annotation))

    def decorate(command: Callable) -> Callable:
        signature = inspect.signature(command, eval_str=True)
        if "overrides" not in signature.parameters:
            raise TypeError(f"{command.__name__} must take an `overrides` parameter")
        own = [p.replace(kind=inspect.Parameter.KEYWORD_ONLY) for p in signature.parameters.values()]
        own = [p for p in own if p.name != "overrides"]
        # The generated options go before the run options every command ends with.
        cut = next((i for i, p in enumerate(own) if p.name == "resume"), len(own))
        params = own[:cut] + made + own[cut:]

        @functools.wraps(command)
        def wrapper(**kwargs: Any) -> Any:
            overrides = {name: kwargs.pop(name) for name in fields}
            for name in tuples:
                overrides[name] = parse_int_list(overrides[name], "--" + name.replace("_", "-"))
            return command(**kwargs, overrides=overrides)

        wrapper.__signature__ = signature.replace(parameters=params)
        wrapper.__annotations__ = {p.name: p.annotation for p in params}
        del wrapper.__wrapped__  # typer must read the signature above, not the command's own
        return wrapper

    return decorate

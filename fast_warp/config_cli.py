"""Dataclass configs <-> command line and JSON.

Every leaf field of a (nested) dataclass becomes a dotted flag: ``--env.num_worlds 64``,
``--train.actor.hidden_dims 128,64,32``, ``--env.com_aware false`` (a bare ``--env.com_aware`` means
true), ``--train.device none`` for optional fields. Literal and Enum fields are validated against their
choices; help text comes from ``field(metadata={"help": ...})`` or the field's trailing ``# comment``.
A typo'd flag fails with the closest valid names. ``to_dict``/``from_dict`` round-trip through JSON.

One home per value: a dataclass may list nested fields it sets itself in a ``DERIVED`` class attribute
(``{"sim.num_worlds": ("num_worlds",)}``: nested path -> the fields it follows). Those get no flag, and a
flag or override naming one is refused with the field(s) to set instead (see docs/CONTRACTS.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import difflib
import enum
import inspect
import json
import re
import sys
import types
import typing
from pathlib import Path
from typing import Any, Literal, TypeVar, Union

T = TypeVar("T")
_TRUE, _FALSE = {"true", "1", "yes", "on", "y", "t"}, {"false", "0", "no", "off", "n", "f"}
_NONE = {"none", "null"}


class ConfigError(ValueError):
    """A config value, key or flag is invalid."""


# ---------------------------------------------------------------- type helpers


def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def _optional_inner(tp: Any) -> Any | None:
    """X for ``X | None`` / ``Optional[X]``, else None."""
    if typing.get_origin(tp) in (Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1 and len(typing.get_args(tp)) == 2:
            return args[0]
    return None


def _choices(tp: Any) -> list[Any] | None:
    if typing.get_origin(tp) is Literal:
        return list(typing.get_args(tp))
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return list(tp)
    return None


def _type_name(tp: Any) -> str:
    inner = _optional_inner(tp)
    if inner is not None:
        return f"{_type_name(inner)} or none"
    if (ch := _choices(tp)) is not None:
        return "{" + ",".join(str(c.value if isinstance(c, enum.Enum) else c) for c in ch) + "}"
    origin = typing.get_origin(tp)
    if origin in (tuple, list):
        args = [a for a in typing.get_args(tp) if a is not Ellipsis]
        return f"comma-separated {_type_name(args[0]) if args else 'str'}"
    return getattr(tp, "__name__", str(tp))


def _metavar(tp: Any) -> str:
    tp = _optional_inner(tp) or tp
    if _choices(tp) is not None:
        return _type_name(tp)
    if typing.get_origin(tp) in (tuple, list):
        return "A,B,..."
    return getattr(tp, "__name__", "VALUE").upper()


def _fixed_len(tp: Any) -> int:
    """Number of values of a fixed-length ``tuple[X, Y, ...]`` of scalars; 0 for anything else."""
    args = typing.get_args(tp)
    if typing.get_origin(tp) is not tuple or not args or args[-1] is Ellipsis:
        return 0
    return len(args) if all(typing.get_origin(a) is None for a in args) else 0


def convert(text: Any, tp: Any, name: str = "value") -> Any:
    """Convert a string (CLI) or JSON value to type ``tp``; raises ConfigError with the field name."""
    inner = _optional_inner(tp)
    if inner is not None:
        if text is None or (isinstance(text, str) and text.strip().lower() in _NONE):
            return None
        return convert(text, inner, name)
    if (ch := _choices(tp)) is not None:
        for c in ch:
            if text == c or str(c.value if isinstance(c, enum.Enum) else c) == str(text):
                return c
        if isinstance(tp, type) and issubclass(tp, enum.Enum):
            for c in ch:
                if str(text) == c.name:
                    return c
        shown = [c.value if isinstance(c, enum.Enum) else c for c in ch]
        raise ConfigError(f"{name}: {text!r} is not one of {shown}")
    origin = typing.get_origin(tp)
    if origin in (tuple, list):
        items = [s.strip() for s in text.split(",") if s.strip()] if isinstance(text, str) else list(text)
        args = typing.get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis:  # fixed-length tuple[X, Y]
            sizes = [_fixed_len(a) for a in args]
            if isinstance(text, str) and all(sizes) and len(items) == sum(sizes) != len(args):
                # nested fixed tuples from one flat list: "a,b,c,d,e,f" -> ((a, b), (c, d), (e, f))
                ends = [sum(sizes[: i + 1]) for i in range(len(sizes))]
                items = [",".join(items[e - n : e]) for e, n in zip(ends, sizes, strict=True)]
            if len(items) != len(args):
                raise ConfigError(f"{name}: expected {len(args)} comma-separated values, got {len(items)}")
            return tuple(convert(v, a, name) for v, a in zip(items, args, strict=True))
        elem = args[0] if args else str
        out = [convert(v, elem, name) for v in items]
        return tuple(out) if origin is tuple else out
    if origin is dict or tp is dict:
        if isinstance(text, str):
            try:
                text = json.loads(text)
            except json.JSONDecodeError as e:
                raise ConfigError(f"{name}: expected a JSON object, got {text!r}") from e
        if not isinstance(text, dict):
            raise ConfigError(f"{name}: expected a JSON object, got {text!r}")
        return text
    if tp is bool:
        if isinstance(text, bool):
            return text
        s = str(text).strip().lower()
        if s in _TRUE:
            return True
        if s in _FALSE:
            return False
        raise ConfigError(f"{name}: expected true/false, got {text!r}")
    if tp is Any:
        return text
    if tp in (int, float):
        try:
            if isinstance(text, bool):
                raise ValueError
            if tp is float:
                return float(text)
            if isinstance(text, str) and re.fullmatch(r"\s*[+-]?\d+\s*", text):
                return int(text)
            f = float(text)  # "1e3" or 64.0 are fine for an int field, 1.5 is not
            if not f.is_integer():
                raise ValueError
            return int(f)
        except (TypeError, ValueError) as e:
            raise ConfigError(f"{name}: expected {tp.__name__}, got {text!r}") from e
    if tp in (str, Path):
        return tp(text)
    if isinstance(tp, type) and isinstance(text, tp):  # e.g. an object-typed field read back from a dict
        return text
    raise ConfigError(f"{name}: unsupported field type {tp!r}")


# ---------------------------------------------------------------- help from comments


def _field_comments(cls: type) -> dict[str, str]:
    """``name: type = value  # comment`` (or a ``# comment`` line right above) for each field."""
    try:
        lines = inspect.getsource(cls).splitlines()
    except (OSError, TypeError):
        return {}
    out, above = {}, []
    for line in lines:
        s = line.strip()
        if s.startswith("#"):
            above.append(s.lstrip("# ").strip())
            continue
        m = re.match(r"^(\w+)\s*:[^#]*?(?:#\s*(.*))?$", s)
        if m and not s.startswith(("def ", "class ")):
            comment = m.group(2) or " ".join(above)
            if comment and not comment.startswith(("fmt:", "noqa", "type:")):
                out.setdefault(m.group(1), comment.strip())
        above = []
    return out


# ---------------------------------------------------------------- flattening


@dataclasses.dataclass
class _Leaf:
    path: str  # dotted path, e.g. "env.num_worlds"
    tp: Any
    default: Any
    help: str


def derived_fields(obj: Any, prefix: str = "") -> dict[str, tuple[str, ...]]:
    """Dotted paths of the nested fields that ``obj``'s dataclasses set themselves -> their sources."""
    out: dict[str, tuple[str, ...]] = {}
    for path, sources in getattr(type(obj), "DERIVED", {}).items():
        out[prefix + path] = tuple(prefix + s for s in sources)
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            out.update(derived_fields(value, prefix + f.name + "."))
    return out


def _leaves(obj: Any, prefix: str = "", _skip: frozenset[str] | None = None) -> list[_Leaf]:
    """Every settable leaf field (derived ones excluded: they have no flag)."""
    skip = frozenset(derived_fields(obj, prefix)) if _skip is None else _skip
    cls = type(obj)
    hints, comments = _hints(cls), _field_comments(cls)
    out = []
    for f in dataclasses.fields(obj):
        value, tp, path = getattr(obj, f.name), hints[f.name], prefix + f.name
        if path in skip:
            continue
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            out += _leaves(value, path + ".", skip)
        else:
            out.append(_Leaf(path, tp, value, f.metadata.get("help") or comments.get(f.name, "")))
    return out


def flag_paths(obj: Any) -> list[str]:
    """The dotted field names that ``build_parser(obj)`` turns into ``--flags``."""
    return [leaf.path for leaf in _leaves(obj)]


def derived_msg(path: str, sources: tuple[str, ...], dash: str = "") -> str:
    src = " and ".join(dash + s for s in sources)
    return f"{dash}{path} is not settable: it follows {src} (one value for both); set {src} instead"


def _fmt_default(v: Any) -> str:
    if isinstance(v, enum.Enum):
        return str(v.value)
    if isinstance(v, (tuple, list)):
        return ",".join(_fmt_default(x) for x in v)  # nested tuples flat, as the flag takes them
    if isinstance(v, bool):
        return str(v).lower()
    return "none" if v is None else str(v)


def replace_path(obj: T, path: str, value: Any) -> T:
    """Copy of dataclass ``obj`` with the (dotted) field ``path`` set to ``value``."""
    head, _, rest = path.partition(".")
    names = [f.name for f in dataclasses.fields(obj)]
    if head not in names:
        raise ConfigError(_unknown_msg(path, names))
    if rest:
        return dataclasses.replace(obj, **{head: replace_path(getattr(obj, head), rest, value)})
    return dataclasses.replace(obj, **{head: value})


def apply_overrides(obj: T, overrides: dict[str, Any], strict: bool = True) -> T:
    """Set dotted fields from strings or values (converted to each field's type).

    ``strict=False`` skips paths that do not exist (for presets over configs owned elsewhere)."""
    leaves = {leaf.path: leaf for leaf in _leaves(obj)}
    derived = derived_fields(obj)
    for path, value in overrides.items():
        if path in derived:
            raise ConfigError(derived_msg(path, derived[path]))
        if path not in leaves:
            if strict:
                raise ConfigError(_unknown_msg(path, list(leaves)))
            continue
        obj = replace_path(obj, path, convert(value, leaves[path].tp, path))
    return obj


def _unknown_msg(name: str, valid: list[str]) -> str:
    close = difflib.get_close_matches(name, valid, n=3, cutoff=0.5)
    hint = f"; did you mean {', '.join(close)}?" if close else ""
    return f"unknown config field {name!r}{hint}"


# ---------------------------------------------------------------- argparse


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> typing.NoReturn:
        self.print_usage()
        self.exit(2, f"{self.prog}: error: {message}\n(see --help for all options)\n")


def build_parser(default: Any, description: str = "", prog: str | None = None) -> argparse.ArgumentParser:
    """argparse parser with one ``--dotted.field`` per leaf of dataclass instance ``default``."""
    parser = _Parser(
        prog=prog,
        usage="%(prog)s [-h] [--FIELD VALUE ...]  (every field is listed below)",
        description=description and description.replace("``", ""),  # RST markup reads as noise in a terminal
        allow_abbrev=False,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    groups: dict[str, argparse._ArgumentGroup] = {}
    for leaf in _leaves(default):
        section = leaf.path.rsplit(".", 1)[0] if "." in leaf.path else "run"
        group = groups.setdefault(section, parser.add_argument_group(f"{section} options"))
        tp = leaf.tp

        def parse(text: str, tp=tp, name=leaf.path) -> Any:
            try:
                return convert(text, tp, name)
            except ConfigError as e:
                raise argparse.ArgumentTypeError(str(e)) from e

        kwargs: dict[str, Any] = {"type": parse, "default": argparse.SUPPRESS, "dest": leaf.path}
        if tp is bool:
            kwargs.update(nargs="?", const="true")
        helptext = f"{leaf.help} " if leaf.help else ""
        kwargs["help"] = f"{helptext}[{_type_name(tp)}; default: {_fmt_default(leaf.default)}]".replace(
            "%", "%%"
        )
        kwargs["metavar"] = _metavar(tp)
        group.add_argument(f"--{leaf.path}", **kwargs)
    return parser


def _attach_dash_values(parser: argparse.ArgumentParser, argv: list[str]) -> list[str]:
    """``--env.ranges -1,2`` -> ``--env.ranges=-1,2``: argparse would take "-1,2" for an option."""
    takes_value = {
        o for a in parser._actions if a.nargs is None and a.option_strings for o in a.option_strings
    }
    known = {o for a in parser._actions for o in a.option_strings}
    out: list[str] = []
    for tok in argv:
        if out and out[-1] in takes_value and tok.startswith("-") and tok.split("=", 1)[0] not in known:
            out[-1] = f"{out[-1]}={tok}"
        else:
            out.append(tok)
    return out


def parse_args(
    default: T, argv: list[str] | None = None, description: str = "", prog: str | None = None
) -> T:
    """Return a copy of dataclass instance ``default`` with the fields given on the command line."""
    parser = build_parser(default, description, prog)
    ns, unknown = parser.parse_known_args(_attach_dash_values(parser, sys.argv[1:] if argv is None else argv))
    if unknown:
        valid = [a for action in parser._actions for a in action.option_strings]
        flag = next((u for u in unknown if u.startswith("-")), unknown[0])
        derived = derived_fields(default)
        if (name := flag.split("=", 1)[0].removeprefix("--")) in derived:
            parser.error(derived_msg(name, derived[name], "--"))
        msg = _unknown_msg(flag.split("=", 1)[0], valid) if flag.startswith("-") else f"unexpected {flag!r}"
        parser.error(msg)
    out = default
    for path, value in vars(ns).items():
        try:
            out = replace_path(out, path, value)
        except ValueError as e:  # a config's own check (__post_init__): one line, exit code 2
            parser.error(f"--{path} {value!r}: {e}")
    return out


# ---------------------------------------------------------------- dict / JSON


def to_dict(obj: Any) -> Any:
    """JSON-able nested dict of a dataclass (Enum -> value, Path -> str, tuple -> list)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, enum.Enum):
        return obj.value
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, (tuple, list)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {str(k): to_dict(v) for k, v in obj.items()}
    return obj


def from_dict(cls: type[T], data: dict, strict: bool = True, _prefix: str = "") -> T:
    """Build ``cls`` from ``to_dict`` output; missing keys keep their defaults, unknown keys raise
    (``strict``) with close matches."""
    hints = _hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    data = _upgrade_legacy(cls, data, _prefix)
    kwargs = {}
    for key, value in data.items():
        if key not in fields:
            if strict:
                raise ConfigError(_unknown_msg(_prefix + key, [_prefix + n for n in fields]))
            continue
        tp = hints[key]
        if dataclasses.is_dataclass(tp) and isinstance(value, dict):
            kwargs[key] = from_dict(tp, value, strict, f"{_prefix}{key}.")
        else:
            kwargs[key] = convert(value, tp, _prefix + key)
    return cls(**kwargs)


def _upgrade_legacy(cls: type, data: dict, prefix: str) -> dict:
    """``data`` with the keys earlier versions stored replaced by today's fields: a dataclass may map an
    old key to a function of its value returning ``{field: value}`` (``LEGACY_FIELDS``). Read-side only
    (stored configs keep loading, strict or not); a legacy key that contradicts its new field is refused."""
    legacy = getattr(cls, "LEGACY_FIELDS", {})
    if not any(k in data for k in legacy):
        return data
    out = {k: v for k, v in data.items() if k not in legacy}
    for old, upgrade in legacy.items():
        if old not in data:
            continue
        for key, value in upgrade(data[old]).items():
            if key in out and convert(out[key], _hints(cls)[key], prefix + key) != value:
                raise ConfigError(
                    f"{prefix}{old}={data[old]!r} (an earlier name) contradicts {prefix}{key}={out[key]!r}"
                )
            out.setdefault(key, value)
    return out


def save_json(obj: Any, path: str | Path) -> Path:
    from fast_warp.atomic import atomic_write_text

    return atomic_write_text(path, json.dumps(to_dict(obj), indent=2) + "\n")


def load_json(cls: type[T], path: str | Path, strict: bool = True) -> T:
    return from_dict(cls, json.loads(Path(path).read_text()), strict)

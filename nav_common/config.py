"""One typed config per process: a (nested) dataclass, settable from one file and from flags, saved with every
checkpoint.

    parser = argparse.ArgumentParser()
    parser.add_argument("--config", help="JSON or TOML file")
    add_dataclass_args(parser, TrainConfig)          # --seed, --ppo.lr, --env.camera.width, --ppo.no-clipped_value_loss
    args = parser.parse_args()
    cfg = config_from_args(TrainConfig, args)        # defaults < --config file < flags
    json.dump(to_dict(cfg), ...)                     # from_dict(TrainConfig, d) gives it back, exactly

Precedence is decided by *which flags were typed*: every flag defaults to argparse.SUPPRESS, so a flag that was
not given is absent from the namespace and cannot shadow the file. Values are checked against the field types
(`int`, `float`, `bool`, `str`, `Path`, `X | None`, `Literal[...]`, `tuple[X, Y]`, `tuple[X, ...]`, `list[X]`,
nested dataclasses); a bad value or an unknown key raises a one-line ValueError naming it (on the command line
argparse turns the same message into its usual usage error).

Presets: a dataclass with a `PRESETS: ClassVar[dict[str, dict]]` gets a `--section.preset NAME` flag (and a
`preset` key in files); the preset's values are applied first and every other key of that section on top.

Help text comes from `field(metadata={"help": ...})`, else the field's attribute docstring, else the trailing
`# comment` on the field's line - the style the configs in this project already use.
"""
from __future__ import annotations

import argparse
import ast
import copy
import dataclasses
import enum
import inspect
import io
import json
import tokenize
import types
import typing
from pathlib import Path
from typing import Any, Literal, Union

_NONE_WORDS = ("none", "null")
_TRUE_WORDS = ("true", "yes", "on", "1")
_FALSE_WORDS = ("false", "no", "off", "0")


# ---- value coercion: one function for file values (native) and flag values (strings) ---------------------------
def _type_name(tp) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _err(where: str, msg: str) -> ValueError:
    return ValueError(f"{where}: {msg}" if where else msg)


def coerce(tp, value, where: str = ""):
    """`value` converted to type `tp`, or a one-line ValueError that names `where`."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (Union, types.UnionType):
        if type(None) in args and (value is None or (isinstance(value, str) and value.lower() in _NONE_WORDS)):
            return None
        errors = []
        for member in (a for a in args if a is not type(None)):
            try:
                return coerce(member, value, where)
            except ValueError as e:
                errors.append(str(e))
        raise ValueError(errors[0]) if len(errors) == 1 else _err(where, f"{value!r} is not a {_type_name(tp)}")
    if value is None:
        raise _err(where, f"None is not allowed (expected {_type_name(tp)})")
    if origin is Literal:
        for choice in args:
            try:
                if coerce(type(choice), value, where) == choice:
                    return choice
            except ValueError:
                pass
        raise _err(where, f"{value!r} is not one of {', '.join(repr(a) for a in args)}")
    if origin in (tuple, list) or tp in (tuple, list):
        if isinstance(value, str):  # "64,64" on the command line
            value = [v.strip() for v in value.split(",") if v.strip()]
        if not isinstance(value, (list, tuple)):
            raise _err(where, f"expected a list, got {value!r}")
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise _err(where, f"expected {len(args)} values, got {len(value)} ({list(value)!r})")
            return tuple(coerce(a, v, f"{where}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
        elem = args[0] if args else Any
        out = [coerce(elem, v, f"{where}[{i}]") for i, v in enumerate(value)]
        return tuple(out) if (origin or tp) is tuple else out
    if origin is dict or tp is dict:
        if not isinstance(value, dict):
            raise _err(where, f"expected a table/object, got {value!r}")
        kt, vt = args if args else (Any, Any)
        return {coerce(kt, k, f"{where}.{k}"): coerce(vt, v, f"{where}.{k}") for k, v in value.items()}
    if dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, dict):
            raise _err(where, f"expected a table/object for {tp.__name__}, got {value!r}")
        return _build(tp, value, None, where + "." if where else "")
    if tp is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in _TRUE_WORDS + _FALSE_WORDS:
            return value.lower() in _TRUE_WORDS
        raise _err(where, f"expected true/false, got {value!r}")
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer():  # 1e6 in a JSON file
            return int(value)
        if isinstance(value, str):
            try:
                return int(value)
            except ValueError:
                try:
                    f = float(value)
                    if f.is_integer():
                        return int(f)
                except ValueError:
                    pass
        raise _err(where, f"expected an integer, got {value!r}")
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        if isinstance(value, str):
            try:
                return float(value)
            except ValueError:
                pass
        raise _err(where, f"expected a number, got {value!r}")
    if tp is str:
        if isinstance(value, str):
            return value
        raise _err(where, f"expected a string, got {value!r}")
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        for m in tp:
            if value in (m, m.value, m.name):
                return m
        raise _err(where, f"{value!r} is not one of {', '.join(m.name for m in tp)}")
    if tp is Path or (isinstance(tp, type) and issubclass(tp, Path)):
        if isinstance(value, (str, Path)):
            return tp(value)
        raise _err(where, f"expected a path, got {value!r}")
    if isinstance(tp, type) and isinstance(value, tp):
        return value
    raise _err(where, f"cannot read {value!r} as {_type_name(tp)}")


# ---- dataclass <-> dict -------------------------------------------------------------------------------------------
def _hints(cls) -> dict:
    # Field annotations are strings under `from __future__ import annotations`: resolve them.
    return typing.get_type_hints(cls)


def _field_default(f: dataclasses.Field):
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


def _build(cls, d: dict, base, prefix: str):
    """cls(...) from dict d, every key checked; fields missing from d come from `base` (an instance whose values
    are the defaults here, e.g. a parent's default_factory) or from the field defaults."""
    fs = {f.name: f for f in dataclasses.fields(cls) if f.init}
    presets = _presets(cls)
    if presets and "preset" in d:  # a named set of values, under the other keys of the same table
        d = dict(d)
        name = d.pop("preset")
        if name not in presets:
            raise ValueError(f"{prefix}preset: {name!r} is not one of {', '.join(repr(p) for p in presets)}")
        start = base if base is not None else cls(**{n: _field_default(f) for n, f in fs.items()
                                                     if _field_default(f) is not dataclasses.MISSING})
        base = dataclasses.replace(start, **presets[name])
    unknown = [k for k in d if k not in fs]
    if unknown:
        raise ValueError(f"unknown config key {prefix}{unknown[0]!r} for {cls.__name__} "
                         f"(known: {', '.join(fs)})")
    hints, kwargs = _hints(cls), {}
    for name, f in fs.items():
        default = getattr(base, name) if base is not None else _field_default(f)
        if name not in d:
            if default is dataclasses.MISSING:
                raise ValueError(f"config key {prefix}{name} is required for {cls.__name__}")
            kwargs[name] = default
            continue
        tp, value = hints[name], d[name]
        if dataclasses.is_dataclass(tp) and isinstance(value, dict):
            # Overlay onto the parent's default for this section, not onto the section class's own defaults.
            kwargs[name] = _build(tp, value, None if default is dataclasses.MISSING else default,
                                  f"{prefix}{name}.")
        else:
            kwargs[name] = coerce(tp, value, f"{prefix}{name}")
    return cls(**kwargs)


def _presets(cls) -> dict[str, dict]:
    """cls.PRESETS ({name: {field: value}}) if the dataclass offers named presets, else {}."""
    return getattr(cls, "PRESETS", None) or {}


def from_dict(cls, d: dict):
    """The dataclass `cls` from a (nested) dict; unknown keys and bad values raise ValueError naming them.
    A config whose settings follow others unless given (TrainConfig: policy.depth from env.camera) fills
    them in its classmethod `fill_derived(d) -> d`, which sees only what the file and flags gave."""
    if not isinstance(d, dict):
        raise ValueError(f"expected a table/object for {cls.__name__}, got {type(d).__name__}")
    fill = getattr(cls, "fill_derived", None)
    return _build(cls, fill(d) if fill else d, None, "")


def to_dict(cfg) -> dict:
    """A JSON/TOML-friendly nested dict (tuples become lists, paths strings, enums their values)."""
    def plain(v):
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            return {f.name: plain(getattr(v, f.name)) for f in dataclasses.fields(v) if f.init}
        if isinstance(v, (list, tuple)):
            return [plain(x) for x in v]
        if isinstance(v, dict):
            return {str(k): plain(x) for k, x in v.items()}
        if isinstance(v, Path):
            return str(v)
        if isinstance(v, enum.Enum):
            return v.value
        return v
    return plain(cfg)


def load_file(path: str | Path) -> dict:
    """A config file as a nested dict: .toml via tomllib, anything else as JSON."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ValueError(f"cannot read config file {path}: {e.strerror}") from None
    if path.suffix.lower() == ".toml":
        try:
            import tomllib
        except ModuleNotFoundError:  # Python 3.10
            import tomli as tomllib
        try:
            return tomllib.loads(text)
        except tomllib.TOMLDecodeError as e:
            raise ValueError(f"config file {path}: {e}") from None
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"config file {path}: invalid JSON: {e}") from None


# ---- argparse -----------------------------------------------------------------------------------------------------
def _field_docs(cls) -> dict[str, str]:
    """{field: text} from the class source and its dataclass bases' ({} if unavailable): a subclass that adds a
    section keeps the base's help. Per field: its attribute docstring, else its trailing comment with the
    comment-only lines indented under it (`#   more`), else the comment block right above it. Whole sentences:
    a help line cut at the end of the first source line read as a sentence stopped midway."""
    docs: dict[str, str] = {}
    for c in reversed(cls.__mro__):
        if dataclasses.is_dataclass(c):
            docs.update(_own_field_docs(c))
    return docs


def _own_field_docs(cls) -> dict[str, str]:
    try:
        src = inspect.getsource(cls)
    except (OSError, TypeError):
        return {}
    lines = src.splitlines()
    indent = len(lines[0]) - len(lines[0].lstrip())
    src = "\n".join(line[indent:] for line in lines)
    comments, alone = {}, set()  # line -> text; the lines that hold nothing but a comment
    for tok in tokenize.generate_tokens(io.StringIO(src).readline):
        if tok.type == tokenize.COMMENT:
            comments[tok.start[0]] = tok.string[1:]
            if not tok.line[:tok.start[1]].strip():
                alone.add(tok.start[0])
    claimed: set[int] = set()  # continuation lines, taken by the field above them

    def trailing(end: int) -> str | None:
        if end not in comments or end in alone:
            return None
        parts, k = [comments[end].strip()], end + 1
        while k in alone and comments[k].startswith("  "):  # "#   more": indented under the text above
            parts.append(comments[k].strip())
            claimed.add(k)
            k += 1
        return " ".join(parts)

    def leading(start: int) -> str | None:
        k, parts = start - 1, []
        while k in alone and k not in claimed and not comments[k].strip().startswith("--"):  # "# -- section --"
            parts.insert(0, comments[k].strip())
            k -= 1
        return " ".join(parts) or None

    docs = {}
    body = ast.parse(src).body[0].body
    for i, node in enumerate(body):
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            nxt = body[i + 1] if i + 1 < len(body) else None
            after = trailing(node.end_lineno)  # first: it claims the continuation lines before the next field
            if (isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant)
                    and isinstance(nxt.value.value, str)):
                docs[node.target.id] = " ".join(inspect.cleandoc(nxt.value.value).split("\n\n")[0].split())
            elif after or leading(node.lineno):
                docs[node.target.id] = after or leading(node.lineno)
    return docs


def _element_type(tp):
    """(element type, nargs) for sequence fields, (tp, None) otherwise."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (Union, types.UnionType):
        inner = [a for a in args if a is not type(None)]
        if len(inner) == 1 and typing.get_origin(inner[0]) in (tuple, list):
            return Any, "+"  # "none" or values: coerce() sorts it out
    if origin is tuple and args and args[-1] is not Ellipsis:
        return Any, "+"  # one "64,64" token or "64 64": the length is checked by coerce()
    if origin in (tuple, list) or tp in (tuple, list):
        return Any, "+"
    return tp, None


def _flag_parser(tp):
    def parse(s: str):
        try:
            return coerce(tp, s)  # argparse prefixes "argument --flag: "
        except ValueError as e:
            raise argparse.ArgumentTypeError(str(e)) from None
    parse.__name__ = _type_name(tp)
    return parse


def add_dataclass_args(parser: argparse.ArgumentParser, cls, prefix: str = "", _defaults=None) -> None:
    """One `--prefix.section.field` flag per leaf field of the (nested) dataclass `cls`; bools get
    `--name/--no-name`. Flags not typed stay out of the parsed namespace (see config_from_args)."""
    hints, docs = _hints(cls), _field_docs(cls)
    group = parser if not prefix else parser.add_argument_group(prefix.rstrip("."))
    if _presets(cls):
        group.add_argument(f"--{prefix}preset", dest=f"{prefix}preset", choices=list(_presets(cls)),
                           default=argparse.SUPPRESS,
                           help="named starting values for this section; the other flags and the file override them")
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        tp, name = hints[f.name], prefix + f.name
        default = getattr(_defaults, f.name) if _defaults is not None else _field_default(f)
        if dataclasses.is_dataclass(tp):
            add_dataclass_args(parser, tp, name + ".", None if default is dataclasses.MISSING else default)
            continue
        help_text = f.metadata.get("help") or docs.get(f.name, "")
        shown = "required" if default is dataclasses.MISSING else f"default: {to_dict(default)!r}"
        help_text = f"{help_text} ({shown})".strip().replace("%", "%%")
        if tp is bool:
            group.add_argument(f"--{name}", dest=name, action=argparse.BooleanOptionalAction,
                               default=argparse.SUPPRESS, help=help_text)
            continue
        elem, nargs = _element_type(tp)
        choices = list(typing.get_args(tp)) if typing.get_origin(tp) is Literal else None
        group.add_argument(f"--{name}", dest=name, type=_flag_parser(elem), nargs=nargs,
                           default=argparse.SUPPRESS, choices=choices, metavar=f.name.upper() if not choices else None,
                           help=help_text)


def _leaf_dests(cls, prefix: str) -> set[str]:
    out = {prefix + "preset"} if _presets(cls) else set()
    for f in dataclasses.fields(cls):
        tp = _hints(cls)[f.name]
        out |= _leaf_dests(tp, f"{prefix}{f.name}.") if dataclasses.is_dataclass(tp) else {prefix + f.name}
    return out


def config_from_args(cls, args: argparse.Namespace | dict | None = None, file: str | Path | dict | None = None,
                     prefix: str = ""):
    """defaults < file (JSON or TOML; `args.config` when `file` is None; or the file's dict, already read)
    < flags actually given. Only the flags add_dataclass_args(parser, cls, prefix) made are read; other parser
    options are left alone."""
    given = dict(vars(args) if isinstance(args, argparse.Namespace) else (args or {}))
    if file is None:
        file = given.get("config")
    if isinstance(file, dict):
        merged = copy.deepcopy(file)  # a copy: the flags below must not write into the caller's dict
    else:
        merged = load_file(file) if file else {}
    if not isinstance(merged, dict):
        raise ValueError(f"config file {file}: the top level must be a table/object")
    for dest in sorted(_leaf_dests(cls, prefix) & set(given)):
        value = given[dest]
        if isinstance(value, list) and len(value) == 1 and isinstance(value[0], str):
            value = value[0]  # one token "64,64" or "none": coerce() reads it
        *sections, leaf = dest[len(prefix):].split(".")
        node = merged
        for s in sections:
            node = node.setdefault(s, {})
            if not isinstance(node, dict):
                raise ValueError(f"config key {s!r} is a section, but the file gives it a value")
        node[leaf] = value
    return from_dict(cls, merged)

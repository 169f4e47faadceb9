"""Config files in, problems out: the reader and the error report hydrod and its virtual board
share (`hydrod.config`, `sim_target.config`).

Reading (`read_layers`) never trusts the file:

- at most `MAX_FILE_BYTES` are read; the text must be UTF-8 (a byte that is not is named by
  offset and line) and must not be binary (a NUL byte);
- YAML is parsed by PyYAML's safe loader with three limits a config never comes near: nesting
  deeper than `MAX_DEPTH` levels, a document that expands (aliases counted at every use) to
  more than `MAX_NODES` nodes (a "billion laughs" file), and a recursive alias are refused
  before anything is built from them; the same key twice in one mapping is an error naming
  both lines (YAML would silently keep the last);
- several files are layered: later files override earlier ones key by key (mappings merge,
  anything else is replaced), and every value remembers the file and line it came from.

Reporting (`issues_from`): each pydantic error becomes an `Issue` (field path, value, message,
file and line), with discriminated-union tags dropped from the path, a "did you mean" for a
misspelt key, and the value shown by a bounded repr (a huge or shared structure is never
stringified whole). A check of the control core or the calibration that refuses (an exception
with `field`, `value` and `reason`, e.g. `ControlConfigError`) is reported at its own path.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import reprlib
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError
from pydantic_core import ErrorDetails

#: bigger than any config (the shipped ones are < 3 KiB); `/dev/zero` must not fill memory
MAX_FILE_BYTES = 1 << 20
#: hydrod's config nests 5 levels deep; PyYAML's composer recurses once per level
MAX_DEPTH = 64
#: every key, value and list item counted, aliases at every use (a config has a few hundred)
MAX_NODES = 100_000

Loc = tuple[str | int, ...]


class _Absent:
    def __repr__(self) -> str:
        return "(absent)"


#: the value of an issue about a key that is not there
ABSENT: Any = _Absent()


@dataclass(frozen=True)
class Issue:
    """One problem: where (`path`, and the `source` file and `line` when known), the value
    found there (`ABSENT` for a missing key) and what is wrong with it."""

    path: str
    value: Any
    message: str
    source: str | None = None
    line: int | None = None
    column: int | None = None

    def text(self, with_source: bool = False) -> str:
        """`path: value — message (line N)`, one line (a file's own problem: the message)."""
        where = []
        if with_source and self.source:
            where.append(self.source)
        if self.line is not None:
            where.append(f"line {self.line}")
        if self.column is not None:
            where.append(f"column {self.column}")
        suffix = f" ({', '.join(where)})" if where else ""
        if self.value is _NO_VALUE:
            text = ": ".join(part for part in (self.path, self.message) if part)
        else:
            text = f"{self.path}: {short_repr(self.value)} — {self.message}"
        return text + suffix

    def as_json(self) -> dict[str, Any]:
        """The issue as a JSON object: path, value (omitted when absent), message, file, line."""
        doc: dict[str, Any] = {"path": self.path or None}
        if self.value is not ABSENT and self.value is not _NO_VALUE:
            doc["value"] = json_value(self.value)
        doc["message"] = self.message
        if self.source is not None:
            doc["file"] = self.source
        if self.line is not None:
            doc["line"] = self.line
        if self.column is not None:
            doc["column"] = self.column
        return doc


#: for issues about a file as a whole (it cannot be read, it is not YAML): no value to show
_NO_VALUE: Any = object()


def file_issue(
    message: str, source: str | None = None, line: int | None = None, column: int | None = None
) -> Issue:
    """An issue about the file itself, not one of its fields."""
    return Issue("", _NO_VALUE, message, source, line, column)


class ConfigError(ValueError):
    """A config that cannot be used; `issues` holds the problems, `errors` one line each."""

    def __init__(self, source: str, errors: Sequence[str | Issue]) -> None:
        self.source = source
        self.issues = [e if isinstance(e, Issue) else Issue(e, _NO_VALUE, "") for e in errors]
        # Name the file of an issue only where it is not the config's one source.
        self.errors = [i.text(i.source not in (None, source)) for i in self.issues]
        super().__init__(f"{source}: invalid config\n" + "\n".join(f"  {e}" for e in self.errors))

    def as_json(self) -> dict[str, Any]:
        """The JSON error document of `check-config --json`."""
        return {"valid": False, "source": self.source, "errors": [i.as_json() for i in self.issues]}


class FieldError(ValueError):
    """A check that refuses one field of the object it validates (`field`; None: the object as
    a whole), with the offending value and the reason: reported at that field's config path."""

    def __init__(self, field: str | None, value: object, reason: str) -> None:
        super().__init__(f"{field}={value!r}: {reason}" if field else reason)
        self.field = field
        self.value = value
        self.reason = reason


# ---- values, shown briefly -------------------------------------------------------------------

_REPR = reprlib.Repr()
_REPR.maxlevel = 2
_REPR.maxdict = 3
_REPR.maxlist = _REPR.maxtuple = _REPR.maxset = _REPR.maxfrozenset = 4
_REPR.maxstring = 50
_REPR.maxother = 40
_REPR.maxlong = 40


def short_repr(value: Any, limit: int = 60) -> str:
    """A value as the error line shows it; bounded work for any value (reprlib's limits)."""
    if value is None:
        return "null"
    if isinstance(value, Mapping):
        return "{...}"
    text = repr(value) if isinstance(value, _Shown | _Absent) else _REPR.repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def json_value(value: Any) -> Any:
    """A value for a JSON document: small scalars as they are, anything else as its short repr."""
    if value is None or isinstance(value, bool):
        return value
    if isinstance(value, int):
        return value if abs(value) < 2**53 else str(value)
    if isinstance(value, float):
        return value if math.isfinite(value) else repr(value)
    if isinstance(value, str) and len(value) <= 200:
        return value
    return short_repr(value)


# ---- reading YAML safely -------------------------------------------------------------------


class _Refused(yaml.YAMLError):
    """A document the loader refuses (too deep, too big, recursive, duplicate keys)."""

    def __init__(self, problem: str, mark: Any) -> None:
        super().__init__(problem)
        self.problem = problem
        self.problem_mark = mark


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader with nesting, expansion and duplicate-key checks."""

    def __init__(self, stream: str) -> None:
        super().__init__(stream)
        self._depth = 0
        self._sizes: dict[int, int] = {}

    def compose_node(self, parent: yaml.Node | None, index: Any) -> yaml.Node:
        event = self.peek_event()  # type: ignore[no-untyped-call]
        self._depth += 1
        if self._depth > MAX_DEPTH:
            raise _Refused(
                f"nesting deeper than {MAX_DEPTH} levels (a config has 5)", event.start_mark
            )
        try:
            node: yaml.Node = super().compose_node(parent, index)  # type: ignore[misc,assignment]
        finally:
            self._depth -= 1
        if isinstance(event, yaml.AliasEvent):
            if id(node) not in self._sizes:  # its anchor's node is still being composed
                raise _Refused("a recursive alias (a node that contains itself)", event.start_mark)
        else:
            self._count(node)
        return node

    def _count(self, node: yaml.Node) -> None:
        """The node's size with every alias expanded, from its children's (memoised)."""
        key = id(node)
        if key in self._sizes:
            return
        size = 1
        if isinstance(node, yaml.SequenceNode):
            children: list[yaml.Node] = list(node.value)
        elif isinstance(node, yaml.MappingNode):
            children = [n for pair in node.value for n in pair]
        else:
            children = []
        for child in children:
            size += self._sizes[id(child)]  # composed (and counted) before their parent
        if size > MAX_NODES:
            raise _Refused(
                f"the document expands to more than {MAX_NODES} values (aliases "
                "counted at every use)",
                node.start_mark,
            )
        self._sizes[key] = size

    def construct_mapping(
        self,
        node: yaml.MappingNode,  # type: ignore[override]
        deep: bool = False,
    ) -> dict[Any, Any]:
        seen: dict[Any, yaml.Mark] = {}
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                continue
            key = self.construct_object(key_node, deep=True)  # type: ignore[no-untyped-call]
            try:
                first = seen.get(key)
            except TypeError:
                continue  # an unhashable key: the constructor reports it
            if first is not None:
                raise _Refused(
                    f"duplicate key {key!r} at line {key_node.start_mark.line + 1} "
                    f"(first at line {first.line + 1}): give each key once",
                    key_node.start_mark,
                )
            seen[key] = key_node.start_mark
        return super().construct_mapping(node, deep=deep)  # type: ignore[no-untyped-call]


def _key_lines(node: yaml.Node, path: Loc, out: dict[Loc, int]) -> None:
    """The line of every key and list item below `node` (bounded: the tree was counted)."""
    if isinstance(node, yaml.MappingNode):
        for key_node, value_node in node.value:
            if isinstance(key_node, yaml.ScalarNode):
                sub = (*path, key_node.value)
                out.setdefault(sub, key_node.start_mark.line + 1)
                _key_lines(value_node, sub, out)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            sub = (*path, i)
            out.setdefault(sub, item.start_mark.line + 1)
            _key_lines(item, sub, out)


def _read_text(path: Path) -> str:
    try:
        with path.open("rb") as f:
            raw = f.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise ConfigError(
            str(path), [file_issue(f"cannot read the file: {exc.strerror or exc}")]
        ) from None
    if len(raw) > MAX_FILE_BYTES:
        raise ConfigError(
            str(path), [file_issue(f"larger than {MAX_FILE_BYTES // 1024} KiB: not a config file")]
        )
    nul = raw.find(b"\0")
    if nul >= 0:
        raise ConfigError(
            str(path),
            [
                file_issue(
                    f"binary data (a NUL byte at offset {nul}): not a YAML text file",
                    line=raw.count(b"\n", 0, nul) + 1,
                )
            ],
        )
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            str(path),
            [
                file_issue(
                    f"not UTF-8 text: byte 0x{raw[exc.start]:02x} at offset {exc.start}",
                    line=raw.count(b"\n", 0, exc.start) + 1,
                )
            ],
        ) from None


def read_yaml(path: str | Path) -> tuple[Any, dict[Loc, int]]:
    """One YAML file (None when empty) and the line of each of its keys; ConfigError on any
    problem, never another exception."""
    p = Path(path)
    text = _read_text(p)
    try:
        loader = _Loader(text)
    except yaml.reader.ReaderError as exc:  # a character YAML does not allow in a document
        line = text.count("\n", 0, exc.position) + 1
        raise ConfigError(
            str(p),
            [
                file_issue(
                    f"YAML syntax error: character #x{exc.character:04x} at offset {exc.position} "
                    "is "
                    "not allowed in YAML (a control character)",
                    line=line,
                )
            ],
        ) from None
    try:
        node = loader.get_single_node()
        lines: dict[Loc, int] = {}
        if node is None:
            return None, lines
        _key_lines(node, (), lines)
        return loader.construct_document(node), lines
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        problem = getattr(exc, "problem", None) or str(exc)
        kind = "refused" if isinstance(exc, _Refused) else "YAML syntax error"
        issue = file_issue(
            f"{kind}: {problem}",
            line=mark.line + 1 if mark else None,
            column=mark.column + 1 if mark else None,
        )
        raise ConfigError(str(p), [issue]) from None
    finally:
        loader.dispose()


@dataclass
class Layers:
    """Config files merged key by key: the data, and where each value came from."""

    data: dict[str, Any]
    sources: list[str]
    #: (file, line) of each key path, from the file that set it last
    origin: dict[Loc, tuple[str, int | None]] = field(default_factory=dict)

    @property
    def source(self) -> str:
        return " + ".join(self.sources) or "<config>"

    def where(self, loc: Loc) -> tuple[str | None, int | None]:
        """The file and line behind `loc`, or of its nearest ancestor that has one."""
        for n in range(len(loc), 0, -1):
            found = self.origin.get(loc[:n])
            if found is not None:
                return found
        return (self.sources[-1] if self.sources else None), None


def merge(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """`over` on top of `base`: mappings merge key by key, anything else is replaced."""
    out = dict(base)
    for key, value in over.items():
        old = out.get(key)
        if isinstance(value, Mapping) and isinstance(old, Mapping):
            out[key] = merge(old, value)
        else:
            out[key] = value
    return out


def read_layers(paths: str | Path | Sequence[str | Path]) -> Layers:
    """Read one file or several (later ones override earlier ones key by key). Each must hold
    a mapping (an empty file is an empty one); ConfigError names the file otherwise."""
    items = [paths] if isinstance(paths, str | Path) else list(paths)
    layers = Layers({}, [str(p) for p in items])
    for p in items:
        data, lines = read_yaml(p)
        if data is None:
            data = {}
        if not isinstance(data, Mapping):
            raise ConfigError(
                str(p),
                [
                    Issue(
                        "(top level)",
                        _type_name(data),
                        "must be a mapping of config keys",
                        str(p),
                        1,
                    )
                ],
            )
        for loc in [loc for loc in layers.origin if loc and loc[0] in data]:
            del layers.origin[loc]  # replaced wholesale unless both are mappings: re-added below
        for loc, line in lines.items():
            layers.origin[loc] = (str(p), line)
        layers.data = merge(layers.data, data)
    return layers


def _type_name(value: Any) -> str:
    return {
        list: "a list",
        str: "a string",
        int: "a number",
        float: "a number",
        bool: "a boolean",
    }.get(type(value), type(value).__name__)


# ---- pydantic errors -> issues ---------------------------------------------------------------

_WRAPPERS = ("function-after[", "function-before[", "function-wrap[", "function-plain[")


def _unwrap(tp: Any) -> Any:
    """Strip Annotated and Optional; a lazily imported type says what it stands for."""
    while True:
        origin = typing.get_origin(tp)
        if origin is typing.Annotated:
            for meta in typing.get_args(tp)[1:]:
                target = getattr(meta, "target_type", None)
                if callable(target):
                    return target()
            tp = typing.get_args(tp)[0]
            continue
        if origin in (typing.Union, types.UnionType):
            args = [a for a in typing.get_args(tp) if a is not type(None)]
            if len(args) == 1:
                tp = args[0]
                continue
        return tp


def _fields_of(tp: Any) -> dict[str, Any] | None:
    """Field name -> type of a pydantic model or a dataclass (None for anything else)."""
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return {name: f.annotation for name, f in tp.model_fields.items()}
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        hints = typing.get_type_hints(tp, include_extras=True)
        return {f.name: hints[f.name] for f in dataclasses.fields(tp) if f.init}
    return None


def _tag_of(member: Any) -> tuple[Any, ...]:
    fields_ = _fields_of(member) or {}
    kind = fields_.get("kind")
    return typing.get_args(kind) if typing.get_origin(kind) is typing.Literal else ()


class _Walk:
    """Follows an error location through the input data and the model's types at once."""

    def __init__(self, root: Any, data: Any, prefix: Loc = ()) -> None:
        self.tp: Any = root
        self.node: Any = data
        self.parts: list[str | int] = list(prefix)

    def step(self, item: str | int) -> None:
        tp = _unwrap(self.tp)
        if isinstance(item, str) and item.startswith(_WRAPPERS):
            return
        origin = typing.get_origin(tp)
        if origin in (typing.Union, types.UnionType):
            # A discriminated union: pydantic puts the member's tag into the location.
            members = [m for m in typing.get_args(tp) if _tag_of(_unwrap(m))]
            chosen = next((m for m in members if item in _tag_of(_unwrap(m))), None)
            if chosen is not None and not (isinstance(self.node, Mapping) and item in self.node):
                self.tp = chosen
                return
        self.parts.append(item)
        fields_ = _fields_of(tp)
        if fields_ is not None:
            self.tp = fields_.get(str(item))
        elif origin in (list, tuple, Sequence) and isinstance(item, int):
            args = typing.get_args(tp)
            self.tp = args[0] if args else None
        elif origin in (dict, Mapping):
            args = typing.get_args(tp)
            self.tp = args[1] if len(args) == 2 else None
        else:
            self.tp = None
        if isinstance(self.node, Mapping):
            self.node = self.node.get(item)
        elif (
            isinstance(self.node, list | tuple)
            and isinstance(item, int)
            and -len(self.node) <= item < len(self.node)
        ):
            self.node = self.node[item]
        else:
            self.node = None

    @property
    def path(self) -> str:
        text = ""
        for part in self.parts:
            text += f"[{part}]" if isinstance(part, int) else ("." if text else "") + part
        return text or "(top level)"

    def known_keys(self) -> list[str]:
        fields_ = _fields_of(_unwrap(self.tp))
        return sorted(fields_) if fields_ is not None else []


_OPS = {"less_than_equal": "<=", "less_than": "<", "greater_than": ">", "greater_than_equal": ">="}


def _bound(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def _reason(err: ErrorDetails) -> str:
    kind = err["type"]
    ctx = err.get("ctx") or {}
    if kind in _OPS:
        return f"must be {_OPS[kind]} {_bound(next(iter(ctx.values()), '?'))}"
    if kind == "missing":
        return "required field is missing"
    if kind == "union_tag_invalid":
        return f"unknown kind; expected one of {ctx.get('expected_tags', '?')}"
    if kind == "union_tag_not_found":
        return f"missing '{str(ctx.get('discriminator', 'kind')).strip(chr(39))}' key"
    if kind == "finite_number":
        return "must be a finite number"
    if kind in ("model_type", "dataclass_type", "model_attributes_type", "dict_type"):
        return "must be a mapping (a section of keys)"
    if kind == "literal_error":
        return f"must be one of {ctx.get('expected', '?')}"
    if kind in ("value_error", "assertion_error"):
        return str(err["msg"]).removeprefix("Value error, ").removeprefix("Assertion failed, ")
    msg = str(err["msg"])
    return msg[:1].lower() + msg[1:]


def _did_you_mean(key: str, known: list[str]) -> str | None:
    """The known key a typo most likely meant: a close spelling, or the one key it begins
    (`kp` for `kp_v_per_mm`: the unit left out)."""
    close = difflib.get_close_matches(key, known, n=1, cutoff=0.6)
    if close:
        return close[0]
    extended = [k for k in known if k.startswith(key + "_")]
    return extended[0] if len(extended) == 1 else None


def issues_from(
    exc: ValidationError, data: Any, root: Any, layers: Layers | None = None, prefix: Loc = ()
) -> list[Issue]:
    """One `Issue` per pydantic error of validating `data` as `root` (a model type).

    `prefix` is where `data` sits in the file (`('sim',)` for a board section); `layers` gives
    each issue its file and line.
    """
    issues: list[Issue] = []
    for err in exc.errors(include_url=False):
        walk = _Walk(root, data, prefix)
        for item in err["loc"]:
            walk.step(item)
        path, value, message = walk.path, err.get("input", ABSENT), _reason(err)
        kind = err["type"]
        loc: Loc = tuple(walk.parts)
        if kind == "missing":
            value = ABSENT
        elif kind in ("extra_forbidden", "unexpected_keyword_argument"):
            key = str(walk.parts[-1]) if walk.parts else ""
            parent = _Walk(root, data)
            for item in err["loc"][:-1]:
                parent.step(item)
            close = _did_you_mean(key, parent.known_keys())
            message = "unknown key (not a field of this section)" + (
                f"; did you mean '{close}'?" if close else ""
            )
        elif kind in ("union_tag_invalid", "union_tag_not_found"):
            key = str((err.get("ctx") or {}).get("discriminator", "kind")).strip("'")
            path = key if path == "(top level)" else f"{path}.{key}"
            loc = (*loc, key)
            tag = (err.get("ctx") or {}).get("tag")
            value = tag if tag is not None else ABSENT
        elif kind == "value_error":
            cause = (err.get("ctx") or {}).get("error")
            reason = getattr(cause, "reason", None)
            if isinstance(reason, str):
                # A check of the control core, the calibration, ...: at its own field.
                sub = getattr(cause, "field", None)
                message = reason
                if sub:
                    path = sub if path == "(top level)" else f"{path}.{sub}"
                    loc = (*loc, *sub.split("."))
                    # What the file says, not the value after coercion ([60, 30], not a tuple).
                    value = _lookup(walk.node, sub.split("."), getattr(cause, "value", ABSENT))
                else:
                    name = str(getattr(cause, "parameter", "")).rsplit(".", 1)[-1]
                    shown = short_repr(getattr(cause, "value", ABSENT))
                    value = _Shown(f"{name}={shown}" if name else "{...}")
        source, line = layers.where(loc) if layers is not None else (None, None)
        issues.append(Issue(path, value, message, source, line))
    return issues


def _lookup(node: Any, keys: list[str], default: Any) -> Any:
    for key in keys:
        if not isinstance(node, Mapping) or key not in node:
            return default
        node = node[key]
    return node


@dataclass(frozen=True)
class _Shown:
    """A value already formatted for the error line (a cross-field check's quantity)."""

    text: str

    def __repr__(self) -> str:
        return self.text


def validate(
    model: type[Any],
    data: Any,
    source: str,
    layers: Layers | None = None,
    prefix: Loc = (),
    error: type[ConfigError] = ConfigError,
) -> Any:
    """`model.model_validate(data)`, with every error as an `Issue` in one `error`."""
    if not isinstance(data, Mapping):
        where = ".".join(str(p) for p in prefix) or "(top level)"
        raise error(
            source, [Issue(where, _Shown(_type_name(data)), "must be a mapping of config keys")]
        )
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise error(source, issues_from(exc, data, model, layers, prefix)) from None
    except RecursionError:
        raise error(source, [file_issue("nested too deeply to validate")]) from None

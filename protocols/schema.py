"""Scenes: TOML files that say what is simulated (system, protocol, outputs).

A scene is validated against the schema of its protocol (``[protocol] kind``): unknown sections or
keys, wrong types and impossible values are refused with a message naming ``section.key``.
``jamjax run SCENE`` takes a path or the name of a bundled scene in ``protocols/scenes/``;
``--set section.key=value`` overrides single values (the value is parsed as TOML).
"""
from __future__ import annotations

import copy
import dataclasses
import pathlib
import tomllib
from typing import Any, Callable

from jamjax.errors import InputError, check_tolerance

SCENES_DIR = pathlib.Path(__file__).parent / "scenes"


@dataclasses.dataclass(frozen=True)
class Field:
    """One scene key: its type, default and allowed range.

    ``lo``/``hi`` bound numbers (open bounds with ``lo_open``/``hi_open``); ``choices`` lists the
    allowed strings; ``required`` keys have no default; ``check(value, name)`` may raise
    :class:`InputError` for rules the range cannot express; ``tolerance=True`` refuses values
    below what float64 resolves (:func:`jamjax.check_tolerance`).
    """

    type: type
    default: Any = None
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    choices: tuple | None = None
    required: bool = False
    tolerance: bool = False
    check: Callable[[Any, str], None] | None = None
    doc: str = ""

    def validate(self, value, name: str):
        t = self.type
        if t is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)  # TOML writes 1 for 1.0
        # bool is a subclass of int in Python: refuse true for an int and 1 for a bool
        if not isinstance(value, t) or (isinstance(value, bool) and t is not bool):
            raise InputError(f"{name} = {value!r}: expected a {t.__name__}")
        if self.lo is not None and (value < self.lo or (self.lo_open and value == self.lo)):
            rel = ">" if self.lo_open else ">="
            raise InputError(f"{name} = {value!r} is out of range: need {name} {rel} {self.lo}")
        if self.hi is not None and (value > self.hi or (self.hi_open and value == self.hi)):
            rel = "<" if self.hi_open else "<="
            raise InputError(f"{name} = {value!r} is out of range: need {name} {rel} {self.hi}")
        if self.choices is not None and value not in self.choices:
            raise InputError(f"{name} = {value!r}: choose one of {', '.join(map(repr, self.choices))}")
        if self.tolerance:
            check_tolerance(name, value)
        if self.check is not None:
            self.check(value, name)
        return value


Schema = dict[str, dict[str, Field]]

# Sections every scene shares. Protocol modules add their own sections and keys.
COMMON: Schema = {
    "scene": {
        "name": Field(str, "unnamed", doc="a label for the run"),
        "description": Field(str, "", doc="free text"),
    },
    "protocol": {
        "kind": Field(str, required=True, doc="which protocol runs the scene"),
    },
}


def _protocols() -> dict[str, tuple[Schema, Callable]]:
    """kind -> (schema, run function). Imported lazily: building the CLI stays cheap."""
    from protocols import aqs
    table = {"aqs": (aqs.SCHEMA, aqs.run)}
    try:
        from protocols import dem_run
    except ImportError:  # the DEM protocol is optional until it lands
        pass
    else:
        table["dem-run"] = (dem_run.SCHEMA, dem_run.run)
    return table


def merge_schema(*schemas: Schema) -> Schema:
    out: Schema = {}
    for s in schemas:
        for sec, fields in s.items():
            out.setdefault(sec, {}).update(fields)
    return out


def bundled_scenes() -> list[str]:
    return sorted(p.stem for p in SCENES_DIR.glob("*.toml"))


def resolve(name_or_path: str) -> pathlib.Path:
    p = pathlib.Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        if not p.exists():
            raise InputError(f"scene file {str(p)!r} does not exist")
        return p
    q = SCENES_DIR / f"{name_or_path}.toml"
    if q.exists():
        return q
    raise InputError(
        f"scene {name_or_path!r} is neither a file nor a bundled scene; bundled scenes: {', '.join(bundled_scenes())}"
    )


def parse_override(text: str) -> tuple[str, str, Any]:
    """``section.key=value`` with value parsed as TOML (bare words become strings)."""
    if "=" not in text or "." not in text.split("=", 1)[0]:
        raise InputError(f"--set {text!r}: write --set section.key=value, e.g. --set system.n=64")
    lhs, rhs = text.split("=", 1)
    sec, key = lhs.strip().split(".", 1)
    try:
        value = tomllib.loads(f"v = {rhs.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = rhs.strip()
    return sec, key, value


def validate(raw: dict, schema: Schema) -> dict:
    """Fill defaults and check every key of ``raw`` against ``schema``; returns a new dict."""
    out: dict = {}
    for sec, body in raw.items():
        if sec not in schema:
            raise InputError(f"unknown section [{sec}]; this protocol knows [{'], ['.join(schema)}]")
        if not isinstance(body, dict):
            raise InputError(f"[{sec}] must be a table of keys")
        for key in body:
            if key not in schema[sec]:
                raise InputError(f"unknown key {sec}.{key}; [{sec}] knows: {', '.join(schema[sec])}")
    for sec, fields in schema.items():
        body = raw.get(sec, {})
        out[sec] = {}
        for key, field in fields.items():
            name = f"{sec}.{key}"
            if key in body:
                out[sec][key] = field.validate(body[key], name)
            elif field.required:
                raise InputError(f"missing required key {name}")
            else:
                out[sec][key] = copy.deepcopy(field.default)
    return out


@dataclasses.dataclass(frozen=True)
class Scene:
    """A validated scene: ``config[section][key]``, the source text and where it came from."""

    config: dict
    source: str
    path: pathlib.Path | None
    overrides: tuple[str, ...] = ()

    @property
    def kind(self) -> str:
        return self.config["protocol"]["kind"]

    @property
    def directory(self) -> pathlib.Path:
        return self.path.parent if self.path is not None else pathlib.Path.cwd()

    def __getitem__(self, section: str) -> dict:
        return self.config[section]

    def to_toml(self) -> str:
        return dump_toml(self.config)


def load(name_or_path: str | pathlib.Path, overrides: list[str] | tuple[str, ...] = ()) -> Scene:
    path = resolve(str(name_or_path))
    text = path.read_text()
    return loads(text, path=path, overrides=overrides)


def loads(text: str, path: pathlib.Path | None = None, overrides=()) -> Scene:
    where = str(path) if path else "<scene>"
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"{where}: not valid TOML: {e}") from None
    for o in overrides:
        sec, key, value = parse_override(o)
        raw.setdefault(sec, {})[key] = value
    kind = raw.get("protocol", {}).get("kind")
    table = _protocols()
    if kind is None:
        raise InputError(f"{where}: missing protocol.kind; choose one of {', '.join(table)}")
    if kind not in table:
        raise InputError(f"{where}: protocol.kind = {kind!r} is unknown; choose one of {', '.join(table)}")
    schema = merge_schema(COMMON, table[kind][0])
    return Scene(validate(raw, schema), text, path, tuple(overrides))


def runner(scene: Scene) -> Callable:
    return _protocols()[scene.kind][1]


def dump_toml(config: dict) -> str:
    """Minimal TOML writer for validated scenes (tables of scalars and lists)."""
    def fmt(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, float):
            return repr(v)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(fmt(x) for x in v) + "]"
        if v is None:
            return '""'
        return str(v)
    lines = []
    for sec, body in config.items():
        lines.append(f"[{sec}]")
        for k, v in body.items():
            if v is None:
                continue
            lines.append(f"{k} = {fmt(v)}")
        lines.append("")
    return "\n".join(lines)

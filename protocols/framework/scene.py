"""Scenes: TOML files that say what is simulated (system, preparation, mechanics, protocol,
outputs).

A scene is validated against the schema of its protocol (``[protocol] kind``, see
:mod:`protocols.framework.registry`): unknown sections or keys, wrong types and impossible values are
refused with a message naming ``section.key``. ``jamjax run SCENE`` takes a path or the name of a
bundled scene in ``protocols/scenes/``; ``--set section.key=value`` overrides single values (the
value is parsed as TOML). A file named in a scene file is relative to that file; one given with
``--set`` is relative to the working directory (:data:`PATH_KEYS`).
"""

from __future__ import annotations

import dataclasses
import pathlib
import tomllib
from typing import Any

from jamjax.errors import InputError
from protocols.framework import registry
from protocols.framework.schema import COMMON, Config, Field, Schema, dump_toml, merge_schema, validate

__all__ = [
    "COMMON",
    "Config",
    "Field",
    "SCENES_DIR",
    "Scene",
    "Schema",
    "bundled_scenes",
    "dump_toml",
    "load",
    "loads",
    "merge_schema",
    "parse_override",
    "resolve",
    "validate",
]

SCENES_DIR = pathlib.Path(__file__).parents[1] / "scenes"
# keys that name a file: inside a scene file relative to that file, given with --set relative to
# the working directory (made absolute when the override is applied)
PATH_KEYS = (("initial", "lammps_data"),)


def bundled_scenes() -> list[str]:
    return sorted(p.stem for p in SCENES_DIR.glob("*.toml"))


def resolve(name_or_path: str) -> pathlib.Path:
    p = pathlib.Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        if not p.exists():
            raise InputError(f"scene file {str(p)!r} does not exist")
        if not p.is_file():
            raise InputError(f"scene {str(p)!r} is a directory; give a .toml file or a bundled scene name")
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

    def data_file(self, must_exist: bool = True) -> pathlib.Path | None:
        """``initial.lammps_data`` as a path (relative ones are relative to the scene's
        directory), None without one; with ``must_exist``, a missing file is refused in one line."""
        path = self.config.get("initial", {}).get("lammps_data")
        if not path:
            return None
        f = pathlib.Path(path)
        f = f if f.is_absolute() else self.directory / f
        if must_exist and not f.exists():
            raise InputError(f"initial.lammps_data = {path!r}: file {str(f)!r} does not exist")
        return f

    @property
    def notes(self) -> list[str]:
        """Messages about old spellings the scene used."""
        return list(getattr(self.config, "notes", []))

    def name(self, section: str, key: str) -> str:
        """``section.key`` as the user wrote it (old spellings kept for messages)."""
        return self.config.name(section, key) if isinstance(self.config, Config) else f"{section}.{key}"

    def __getitem__(self, section: str) -> dict:
        return self.config[section]

    def to_toml(self) -> str:
        """The resolved scene (every key, overrides applied) as TOML."""
        return dump_toml(self.config)


def load(name_or_path: str | pathlib.Path, overrides: list[str] | tuple[str, ...] = ()) -> Scene:
    path = resolve(str(name_or_path))
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise InputError(f"scene file {str(path)!r} is not a text file (not UTF-8)") from None
    return loads(text, path=path, overrides=overrides)


def loads(text: str, path: pathlib.Path | None = None, overrides=()) -> Scene:
    where = str(path) if path else "<scene>"
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"{where}: not valid TOML: {e}") from None
    for o in overrides:
        sec, key, value = parse_override(o)
        if (sec, key) in PATH_KEYS and isinstance(value, str) and value:
            value = str(pathlib.Path.cwd() / pathlib.Path(value).expanduser())
        body = raw.setdefault(sec, {})
        if not isinstance(body, dict):
            raise InputError(f"--set {o!r}: {sec} is not a section of the scene")
        body[key] = value
    kind = raw.get("protocol", {}).get("kind")
    kinds = ", ".join(registry.KINDS)
    if kind is None:
        raise InputError(f"{where}: missing protocol.kind; choose one of {kinds}")
    if kind not in registry.KINDS:
        raise InputError(f"{where}: protocol.kind = {kind!r} is unknown; choose one of {kinds}")
    schema = merge_schema(COMMON, registry.schema(kind))
    _other_protocols_keys(raw, schema, kind)
    return Scene(validate(raw, schema), text, path, tuple(overrides))


def _other_protocols_keys(raw: dict, schema, kind: str) -> None:
    """Refuse a key (or section) this protocol does not know but another one does, naming both."""
    from protocols.framework.schema import translate

    raw = translate(raw)[0]
    for sec, body in raw.items():
        keys = (
            [None] if sec not in schema else [k for k in body if k not in schema[sec]] if isinstance(body, dict) else []
        )
        for key in keys:
            owners = []
            for other in registry.KINDS:
                theirs = merge_schema(COMMON, registry.schema(other)) if other != kind else {}
                if sec in theirs and (key is None or key in theirs[sec]):
                    owners.append(other)
            if owners:
                what = f"section [{sec}]" if key is None else f"{sec}.{key}"
                raise InputError(
                    f"{what} belongs to the {' and '.join(owners)} protocol{'s' * (len(owners) > 1)}, not to {kind} "
                    f"(protocol.kind): remove it, or set protocol.kind = {owners[0]!r}"
                )

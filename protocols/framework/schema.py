"""Scene schemas: the keys a protocol accepts, their types, defaults and ranges, and validation.

Every protocol module declares ``SCHEMA`` (section -> key -> :class:`Field`); :data:`COMMON` holds
the sections every scene shares (``[scene]``, ``protocol.kind`` and the runner's cadence keys in
``[outputs]``). Old spellings in :data:`RENAMED_SECTIONS` and :data:`RENAMED_KEYS` are still read,
with a note that names the new one; keys that are gone (:data:`RETIRED_KEYS`) are still read by a
rule of their own (a note, or a one-line refusal that says why). This module imports no protocol at
module level (the registry does), so there is no import circle.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from typing import Any, Callable

from jamjax.errors import FLOAT32_EPS, InputError, check_tolerance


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
        if t is float and not math.isfinite(value):
            raise InputError(f"{name} = {value!r}: expected a finite number")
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

# Sections and keys every scene shares; protocol schemas add theirs and may change defaults.
COMMON: Schema = {
    "scene": {
        "name": Field(str, "unnamed", doc="a label for the run"),
        "description": Field(str, "", doc="free text"),
    },
    "protocol": {
        "kind": Field(str, required=True, doc="which protocol runs the scene (see `jamjax run --help`)"),
    },
    "outputs": {
        "save_every": Field(int, 10, lo=1, doc="steps between saved frames (trajectory.h5)"),
        "checkpoint_every": Field(int, 20, lo=1, doc="steps between checkpoints"),
    },
}

# Old spellings still read (one release): a whole section, or one key moved to another section.
RENAMED_SECTIONS = {"dem": "mechanics"}
RENAMED_KEYS = {
    ("protocol", "save_every"): ("outputs", "save_every"),
    ("protocol", "checkpoint_every"): ("outputs", "checkpoint_every"),
}


def _retired_dtype(value, name: str, cfg: dict) -> str:
    """``mechanics.dtype``: jamjax runs in float64 only (docs/physics.md, "Floating point"). "float64"
    is read with a note; "float32" is refused with the reason for the scene's protocol: the FIRE
    force tolerance (a scene with ``mechanics.f_tol``) or the DEM's slow shear."""
    if value == "float64":
        return (
            f"{name} is no longer a key: jamjax runs in float64 only; ignored (remove it: it goes in the next release)"
        )
    if value != "float32":
        raise InputError(f"{name} = {value!r}: no longer a key (jamjax runs in float64 only); remove it")
    mech = cfg.get("mechanics", {})
    if "f_tol" in mech:  # a minimisation to a force tolerance (the frictionless AQS)
        reach = 10 * FLOAT32_EPS  # forces of size 1 (eps = 1, unit diameters) summed in float32
        if mech["f_tol"] < reach:
            raise InputError(
                f"{name} = 'float32' cannot reach mechanics.f_tol = {mech['f_tol']:g}: float32 resolves forces "
                f"of size 1 to about {reach:.1e}; use mechanics.f_tol >= {reach:.1e} or remove {name} (float64)"
            )
        raise InputError(
            f"{name} = 'float32' is not built: at the force tolerances float32 reaches (>= {reach:.1e}) the "
            "contacts of an unjammed state cannot be told from residual overlaps and the f_tol = 1e-6 row of "
            f"docs/speed-accuracy.md loses the rigid cluster (Z_NR off by 4); remove {name} (float64)"
        )
    from protocols.dem_run import DT_DEFAULT  # only when asked (dem_run imports this module)

    ulp = FLOAT32_EPS / 2  # a fractional coordinate in [1/2, 1) in float32
    raise InputError(
        f"{name} = 'float32' is not built for the DEM: float32 resolves a fractional position to {ulp:.1e} of "
        f"the box, and below a shear rate of about {ulp * 4 / DT_DEFAULT:.0e} one time step (t_c / 50) moves a "
        f"particle less than that, so slow shear would be lost to rounding; remove {name} (float64)"
    )


# Keys that are gone but still read (scene keys are a user contract): (section, key) ->
# rule(value, name, config) -> a note, or an InputError that says why. ``config`` holds the other
# keys, validated; the key itself does not enter the Config.
RETIRED_KEYS: dict[tuple[str, str], Callable[[Any, str, dict], str]] = {
    ("mechanics", "dtype"): _retired_dtype,
}


class Config(dict):
    """A validated scene, ``config[section][key]``. ``spelling`` maps ``(section, key)`` to the
    name the user wrote where an old spelling was used; ``notes`` say what was renamed."""

    spelling: dict
    notes: list

    def name(self, section: str, key: str) -> str:
        """The key as the user wrote it (``dem.mu`` for a scene still using ``[dem]``)."""
        return getattr(self, "spelling", {}).get((section, key), f"{section}.{key}")


def translate(raw: dict) -> tuple[dict, dict, list[str]]:
    """Move old spellings to their new places: ``(raw, spelling, notes)``."""
    raw = {sec: (dict(body) if isinstance(body, dict) else body) for sec, body in raw.items()}
    spelling, notes = {}, []
    for old, new in RENAMED_SECTIONS.items():
        if old in raw and isinstance(raw[old], dict):
            body = raw.pop(old)
            target = raw.setdefault(new, {})
            for key, value in body.items():
                if key in target:
                    raise InputError(
                        f"{old}.{key} and {new}.{key} are both set; [{old}] is the old name of [{new}]: keep one"
                    )
                target[key] = value
                spelling[(new, key)] = f"{old}.{key}"
            notes.append(
                f"section [{old}] is now [{new}]; read as [{new}] (rename it: the old name goes in the next release)"
            )
    for (osec, okey), (nsec, nkey) in RENAMED_KEYS.items():
        body = raw.get(osec)
        if isinstance(body, dict) and okey in body:
            target = raw.setdefault(nsec, {})
            if nkey in target:
                raise InputError(
                    f"{osec}.{okey} and {nsec}.{nkey} are both set; {osec}.{okey} is the old name: keep one"
                )
            target[nkey] = body.pop(okey)
            spelling[(nsec, nkey)] = f"{osec}.{okey}"
            notes.append(
                f"{osec}.{okey} is now {nsec}.{nkey}; read as {nsec}.{nkey} (the old name goes in the next release)"
            )
    return raw, spelling, notes


def merge_schema(*schemas: Schema) -> Schema:
    out: Schema = {}
    for s in schemas:
        for sec, fields in s.items():
            out.setdefault(sec, {}).update(fields)
    return out


def validate(raw: dict, schema: Schema) -> Config:
    """Fill defaults and check every key of ``raw`` against ``schema``; returns a new
    :class:`Config` (old spellings translated, see :data:`RENAMED_SECTIONS`)."""
    raw, spelling, notes = translate(raw)
    out = Config()
    out.spelling, out.notes = spelling, notes
    for sec, body in raw.items():
        if sec not in schema:
            raise InputError(f"unknown section [{sec}]; this protocol knows [{'], ['.join(schema)}]")
        if not isinstance(body, dict):
            raise InputError(f"[{sec}] must be a table of keys")
        for key in body:
            if key not in schema[sec] and (sec, key) not in RETIRED_KEYS:
                raise InputError(f"unknown key {sec}.{key}; [{sec}] knows: {', '.join(schema[sec])}")
    for sec, fields in schema.items():
        body = raw.get(sec, {})
        out[sec] = {}
        for key, field in fields.items():
            name = out.name(sec, key)
            if key in body:
                out[sec][key] = field.validate(body[key], name)
            elif field.required:
                raise InputError(f"missing required key {name}")
            else:
                out[sec][key] = copy.deepcopy(field.default)
    for (sec, key), rule in RETIRED_KEYS.items():
        body = raw.get(sec, {})
        if key in body and key not in schema.get(sec, {}):
            out.notes.append(rule(body[key], out.name(sec, key), out))
    return out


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

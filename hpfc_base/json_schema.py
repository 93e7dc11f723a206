"""JSON Schema (draft 2020-12) of a config dataclass, made from the same field metadata
that :func:`hpfc_base.schema.build` checks (one source of truth).

What maps to what:

* ``int`` / ``float`` with :func:`~hpfc_base.schema.number` bounds -> ``integer`` /
  ``number`` with ``minimum`` (ge), ``exclusiveMinimum`` (gt), ``maximum`` (le),
  ``exclusiveMaximum`` (lt); ``bool`` -> ``boolean``;
* :func:`~hpfc_base.schema.choice` -> ``enum``; :func:`~hpfc_base.schema.text` -> ``string``;
* :func:`~hpfc_base.schema.vector` (``tuple[X, ...]``) -> ``array`` with ``minItems`` /
  ``maxItems`` and the element's schema (its bounds, or a nested object);
* ``Mapping[str, X]`` -> a non-empty ``object`` whose every value is an ``X``;
* a nested dataclass -> ``{"$ref": "#/$defs/Name"}``, each class defined once under ``$defs``;
* ``required``: the fields without a default; ``additionalProperties: false`` because
  :func:`~hpfc_base.schema.build` refuses unknown keys;
* ``description``: the field's ``doc`` (for an object: the class docstring), ``default``:
  the field's default (a non-finite default is left out: JSON has no NaN).

What the schema cannot say, and only the loader checks: that a number is finite (YAML
``.nan``/``.inf`` within unbounded directions; JSON has neither) and the relations between
fields that a ``__post_init__`` checks (marked with a ``$comment`` on that object).
"""

from __future__ import annotations

import contextlib
import dataclasses
import inspect
import json
import math
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from hpfc_base.schema import Bounds

DRAFT = "https://json-schema.org/draft/2020-12/schema"

#: the suffix of a schema file: ``bus`` -> ``bus.schema.json``
SCHEMA_SUFFIX = ".schema.json"

_POST_INIT_COMMENT = "the loader also checks relations between these fields (__post_init__)"


def _class_doc(cls: type) -> str:
    """The docstring ``cls`` declares ('' for the one @dataclass makes up)."""
    doc = cls.__dict__.get("__doc__") or ""
    if doc.startswith(f"{cls.__name__}("):  # the signature that @dataclass puts in
        return ""
    return inspect.cleandoc(doc)


def _json_default(value: Any) -> Any:
    """``value`` as JSON data; raises ``ValueError`` if it has a non-finite float."""
    if isinstance(value, float) and not math.isfinite(value):
        raise ValueError("non-finite")
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        out = {}
        for f in dataclasses.fields(value):
            v = getattr(value, f.name)
            if (
                isinstance(v, float)
                and math.isnan(v)
                and isinstance(f.default, float)
                and math.isnan(f.default)
            ):
                continue  # left out = the field's own (NaN) default, which is what it is
            out[f.name] = _json_default(v)
        return out
    if isinstance(value, Mapping):
        return {str(k): _json_default(v) for k, v in value.items()}
    if isinstance(value, (tuple, list)):
        return [_json_default(v) for v in value]
    return value


def _bounds_schema(bounds: Bounds) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, word in (
        ("ge", "minimum"),
        ("gt", "exclusiveMinimum"),
        ("le", "maximum"),
        ("lt", "exclusiveMaximum"),
    ):
        v = getattr(bounds, key)
        if v is not None:
            out[word] = v
    return out


class _Builder:
    """Walks a dataclass and its nested ones, collecting ``$defs``."""

    def __init__(self) -> None:
        self.defs: dict[str, dict[str, Any]] = {}
        self._names: dict[type, str] = {}

    def ref(self, cls: type) -> dict[str, Any]:
        if cls not in self._names:
            name = cls.__name__
            if name in self.defs:  # two classes of one name in different modules
                name = f"{cls.__module__}.{cls.__qualname__}"
            self._names[cls] = name
            self.defs[name] = {}  # reserved before the walk, for classes that nest themselves
            self.defs[name] = self.object(cls)
        return {"$ref": f"#/$defs/{self._names[cls]}"}

    def object(self, cls: type) -> dict[str, Any]:
        hints = typing.get_type_hints(cls)
        out: dict[str, Any] = {"type": "object"}
        doc = _class_doc(cls)
        if doc:
            out["description"] = doc
        if "__post_init__" in cls.__dict__:
            out["$comment"] = _POST_INIT_COMMENT
        props: dict[str, Any] = {}
        required = []
        for f in dataclasses.fields(cls):  # type: ignore[arg-type]
            props[f.name] = self.field(f, hints[f.name])
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                required.append(f.name)
        out["properties"] = props
        if required:
            out["required"] = required
        out["additionalProperties"] = False
        return out

    def field(self, f: dataclasses.Field, tp: Any) -> dict[str, Any]:
        schema = dict(self.value(tp, f.metadata, f"{f.name}"))
        doc = f.metadata.get("doc", "")
        if doc:
            schema["description"] = doc
        default = f.default
        if f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        if default is not dataclasses.MISSING:
            with contextlib.suppress(ValueError):  # JSON has no NaN: then no default
                schema["default"] = _json_default(default)
        return schema

    def value(self, tp: Any, md: Mapping[str, Any], where: str) -> dict[str, Any]:
        """The schema of a value of type ``tp`` with field metadata ``md`` (as
        :func:`hpfc_base.schema._convert` reads them)."""
        origin = typing.get_origin(tp)
        bounds: Bounds = md.get("bounds", Bounds())
        if dataclasses.is_dataclass(tp):
            return self.ref(tp)  # type: ignore[arg-type]
        if tp is bool:
            return {"type": "boolean"}
        if tp is int or tp is float:
            return {"type": "integer" if tp is int else "number", **_bounds_schema(bounds)}
        if tp is str:
            choices = md.get("choices")
            return {"type": "string", "enum": list(choices)} if choices else {"type": "string"}
        if origin is tuple:
            elem_tp = typing.get_args(tp)[0]
            length = md.get("length")
            min_len = md.get("min_length", 1)
            out: dict[str, Any] = {"type": "array", "items": self.value(elem_tp, {"bounds": bounds}, where)}
            if length is not None:  # build: n == length and n >= min_length
                out["minItems"] = max(length, min_len)
                out["maxItems"] = length
            elif min_len > 0:
                out["minItems"] = min_len
            return out
        if origin is dict or origin is Mapping:
            _key_tp, val_tp = typing.get_args(tp)
            return {
                "type": "object",
                "minProperties": 1,
                "additionalProperties": self.value(val_tp, {}, where),
            }
        raise TypeError(f"json_schema: unsupported field type {tp!r} at {where}")  # programming error


def dataclass_schema(cls: type, *, title: str = "", description: str = "") -> dict[str, Any]:
    """The JSON Schema of a YAML mapping that :func:`hpfc_base.schema.build` turns into
    ``cls``. ``title`` / ``description`` default to the class name / docstring."""
    b = _Builder()
    root = b.object(cls)
    out: dict[str, Any] = {"$schema": DRAFT, "title": title or cls.__name__}
    if description:
        root["description"] = description
    out.update(root)
    if b.defs:
        out["$defs"] = b.defs
    return out


def schema_text(schema: Mapping[str, Any]) -> str:
    """The text of a schema file: indented JSON, key order kept, a final newline."""
    return json.dumps(schema, indent=2, ensure_ascii=False, allow_nan=False) + "\n"


def write_schema_files(schemas: Mapping[str, Mapping[str, Any]], out_dir: Path) -> list[Path]:
    """Write each ``name -> schema`` to ``out_dir/NAME.schema.json`` (creating
    ``out_dir``); return the paths written, in the order of ``schemas``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written = []
    for name, schema in schemas.items():
        p = out_dir / f"{name}{SCHEMA_SUFFIX}"
        p.write_text(schema_text(schema), encoding="utf-8")
        written.append(p)
    return written

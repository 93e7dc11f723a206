"""Validated loading of YAML mappings into frozen dataclasses.

Every config dataclass (:mod:`hpfc_base.robot`, ``hpfc_hil.config``,
``drivers.bus_config``, the scenarios) declares its constraints in field metadata (built
with :func:`number`, :func:`vector`, :func:`choice`). :func:`build`
walks the dataclass fields, checks the incoming mapping and raises one
:class:`ConfigError` at the first problem, naming

* the key path (``pfc.t_ref[1]``),
* the value that was given,
* what is accepted.

Kinds of error: unknown key, missing key, wrong type, non-finite number, number out of
range, wrong vector length, value not among the choices; and for a file: cannot be read
(missing, a directory, no permission), not UTF-8 (with the byte offset), not YAML.
"""

from __future__ import annotations

import copyreg
import dataclasses
import math
import re
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import yaml

T = TypeVar("T")


class _NoValue:
    """The type of :data:`NO_VALUE`."""

    def __repr__(self) -> str:
        return "<no value>"


#: ``value`` of a :class:`ConfigError` about a whole file (unreadable, not UTF-8, not
#: YAML): the message then reads ``PATH problem; accepted: ...`` without ``= value``.
NO_VALUE: Any = _NoValue()


class ConfigError(ValueError):
    """A configuration value is wrong; the message names the key path, the value and
    the accepted range."""

    def __init__(self, path: str, value: Any, accepted: str, problem: str = "is invalid"):
        self.path = path
        self.value = value
        self.accepted = accepted
        self.problem = problem
        shown = "" if value is NO_VALUE else f" = {value!r}"
        super().__init__(f"{path or '<root>'}{shown} {problem}; accepted: {accepted}")


@dataclass(frozen=True)
class Bounds:
    """Numeric bounds for a scalar or for every element of a vector."""

    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    integer: bool = False

    def describe(self) -> str:
        parts = []
        if self.gt is not None:
            parts.append(f"> {self.gt:g}")
        if self.ge is not None:
            parts.append(f">= {self.ge:g}")
        if self.lt is not None:
            parts.append(f"< {self.lt:g}")
        if self.le is not None:
            parts.append(f"<= {self.le:g}")
        kind = "an integer" if self.integer else "a finite number"
        return kind + (" " + " and ".join(parts) if parts else "")

    def contains(self, v: float) -> bool:
        return not (
            (self.gt is not None and not v > self.gt)
            or (self.ge is not None and not v >= self.ge)
            or (self.lt is not None and not v < self.lt)
            or (self.le is not None and not v <= self.le)
        )


def number(
    *,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    default: Any = dataclasses.MISSING,
    doc: str = "",
) -> Any:
    """A scalar field (float or int, as annotated) with bounds."""
    md = {"bounds": Bounds(ge=ge, gt=gt, le=le, lt=lt), "doc": doc}
    return dataclasses.field(default=default, metadata=md)


def vector(
    length: int | None,
    *,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    min_length: int = 1,
    default: Any = dataclasses.MISSING,
    doc: str = "",
) -> Any:
    """A ``tuple[float, ...]`` field of a fixed ``length`` (or any length >=
    ``min_length`` when ``length`` is None), each element within the bounds."""
    md = {
        "bounds": Bounds(ge=ge, gt=gt, le=le, lt=lt),
        "length": length,
        "min_length": min_length,
        "doc": doc,
    }
    if default is not dataclasses.MISSING:
        return dataclasses.field(default=default, metadata=md)
    return dataclasses.field(metadata=md)


def text(*, default: Any = dataclasses.MISSING, doc: str = "") -> Any:
    """A free string field."""
    return dataclasses.field(default=default, metadata={"doc": doc})


def choice(*options: str, default: Any = dataclasses.MISSING, doc: str = "") -> Any:
    """A string field restricted to ``options``."""
    return dataclasses.field(default=default, metadata={"choices": options, "doc": doc})


def _read_only(data: dict) -> types.MappingProxyType:
    """A read-only mapping of ``data`` (what a config's mapping unpickles into)."""
    return types.MappingProxyType(data)


# configs hold read-only mappings: pickle them as their items (a process pool's tasks)
copyreg.pickle(types.MappingProxyType, lambda m: (_read_only, (dict(m),)))


def _join(path: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


def _type_name(v: Any) -> str:
    return type(v).__name__ if v is not None else "null"


def _check_number(path: str, v: Any, bounds: Bounds, want_int: bool) -> float | int:
    accepted = Bounds(**{**dataclasses.asdict(bounds), "integer": want_int}).describe()
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(path, v, accepted, f"has the wrong type ({_type_name(v)})")
    if want_int and not isinstance(v, int):
        if not float(v).is_integer():
            raise ConfigError(path, v, accepted, "is not an integer")
        v = int(v)
    if not want_int and not math.isfinite(v):
        raise ConfigError(path, v, accepted, "is not finite")
    if not bounds.contains(v):
        raise ConfigError(path, v, accepted, "is out of range")
    return int(v) if want_int else float(v)


def _convert(path: str, value: Any, tp: Any, md: Mapping[str, Any]) -> Any:
    origin = typing.get_origin(tp)
    bounds: Bounds = md.get("bounds", Bounds())
    if dataclasses.is_dataclass(tp):
        return build(tp, value, path)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(path, value, "true or false", f"has the wrong type ({_type_name(value)})")
        return value
    if tp is float or tp is int:
        return _check_number(path, value, bounds, tp is int)
    if tp is str:
        choices = md.get("choices")
        accepted = "one of " + ", ".join(repr(c) for c in choices) if choices else "a string"
        if not isinstance(value, str):
            raise ConfigError(path, value, accepted, f"has the wrong type ({_type_name(value)})")
        if choices and value not in choices:
            raise ConfigError(path, value, accepted, "is not one of the choices")
        return value
    if origin is tuple:
        elem_tp = typing.get_args(tp)[0]
        length = md.get("length")
        min_len = md.get("min_length", 1)
        accepted = _describe_type(tp, md)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(path, value, accepted, f"has the wrong type ({_type_name(value)})")
        n = len(value)
        if (length is not None and n != length) or n < min_len:
            raise ConfigError(path, value, accepted, f"has the wrong length ({n})")
        elem_md = {"bounds": bounds}
        return tuple(_convert(_join(path, i), v, elem_tp, elem_md) for i, v in enumerate(value))
    if origin is dict or origin is Mapping:
        _key_tp, val_tp = typing.get_args(tp)
        if not isinstance(value, Mapping) or not value:
            raise ConfigError(
                path,
                value,
                "a non-empty mapping of name -> settings",
                f"has the wrong type ({_type_name(value)})",
            )
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise ConfigError(_join(path, str(k)), k, "string keys", "has a non-string key")
            out[k] = _convert(_join(path, k), v, val_tp, {})
        return types.MappingProxyType(out)
    raise TypeError(f"schema: unsupported field type {tp!r} at {path}")  # programming error


def build(cls: type[T], data: Any, path: str = "") -> T:
    """Check ``data`` against dataclass ``cls`` and return a frozen instance.

    Raises :class:`ConfigError` at the first problem. ``__post_init__`` of ``cls`` may
    raise further :class:`ConfigError` for relations between fields.
    """
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    accepted_keys = ", ".join(fields)
    if not isinstance(data, Mapping):
        raise ConfigError(
            path, data, f"a mapping with keys {accepted_keys}", f"has the wrong type ({_type_name(data)})"
        )
    for key in data:
        if key not in fields:
            raise ConfigError(_join(path, str(key)), data[key], f"keys {accepted_keys}", "is an unknown key")
    hints = typing.get_type_hints(cls)
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        p = _join(path, name)
        if name not in data:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                tp = hints[name]
                raise ConfigError(p, NO_VALUE, _describe_type(tp, f.metadata), "is missing")
            continue
        kwargs[name] = _convert(p, data[name], hints[name], f.metadata)
    try:
        return cls(**kwargs)
    except ConfigError as e:  # from __post_init__: its path is relative to cls
        if not path:
            raise
        raise ConfigError(_join(path, e.path), e.value, e.accepted, e.problem) from None


def _describe_type(tp: Any, md: Mapping[str, Any]) -> str:
    """What a field accepts, in words (the ``accepted`` part of an error)."""
    bounds: Bounds = md.get("bounds", Bounds())
    if dataclasses.is_dataclass(tp):
        return "a mapping with keys " + ", ".join(f.name for f in dataclasses.fields(tp))
    if typing.get_origin(tp) is tuple:
        elem_tp = typing.get_args(tp)[0]
        length = md.get("length")
        want = f"exactly {length}" if length is not None else f"at least {md.get('min_length', 1)}"
        elem = (
            "mappings"
            if dataclasses.is_dataclass(elem_tp)
            else "strings"
            if elem_tp is str
            else Bounds(**{**dataclasses.asdict(bounds), "integer": elem_tp is int})
            .describe()
            .replace("a finite number", "finite numbers")
            .replace("an integer", "integers")
        )
        return f"a list of {want} {elem}"
    if md.get("choices"):
        return "one of " + ", ".join(repr(c) for c in md["choices"])
    if tp is bool:
        return "true or false"
    if tp is str:
        return "a string"
    return Bounds(**{**dataclasses.asdict(bounds), "integer": tp is int}).describe()


class _Loader(yaml.SafeLoader):
    """SafeLoader that also reads ``1e2`` / ``1.0e-8`` as floats (YAML 1.2 style);
    plain PyYAML (YAML 1.1) would read them as strings."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def field_bounds(cls: type, name: str) -> Bounds:
    """The :class:`Bounds` that field ``name`` of config dataclass ``cls`` declares (for
    a vector: those of each element), so that other checks can use exactly the same range."""
    for f in dataclasses.fields(cls):
        if f.name == name:
            return f.metadata.get("bounds", Bounds())
    raise KeyError(f"{cls.__name__} has no field {name!r}")  # programming error


#: the Zenoh endpoints accepted by the command line, in words (the ``accepted`` of errors)
ENDPOINT_FORMS = (
    "local (the daemon's Unix socket), or a Zenoh endpoint tcp/HOST:PORT, tls/HOST:PORT, "
    "quic/HOST:PORT or udp/HOST:PORT (HOST a name, an IPv4 address or [IPv6]; PORT 1-65535), "
    "or unixsock-stream/PATH; e.g. tcp/127.0.0.1:7447"
)
_HOST_PORT_PROTOCOLS = ("tcp", "tls", "quic", "udp")
_HOST_PORT = re.compile(
    r"^(?:\[[0-9A-Fa-f:.]+(?:%[\w.-]+)?\]|[A-Za-z0-9](?:[A-Za-z0-9._-]*[A-Za-z0-9])?):(?P<port>[0-9]+)$"
)


def endpoint_problem(text: str) -> str | None:
    """What is wrong with Zenoh endpoint ``text`` (``None``: nothing), as the
    ``problem`` part of an error; the accepted forms are :data:`ENDPOINT_FORMS`.

    ``PROTOCOL/ADDRESS[?metadata][#config]``: PROTOCOL is tcp, tls, quic or udp with
    ADDRESS ``HOST:PORT``, or unixsock-stream with a socket path.
    """
    if text == "local":  # the daemon's Unix socket (hpfc_hil/service/endpoints.py)
        return None
    protocol, slash, rest = text.partition("/")
    if not slash:
        return "is not of the form PROTOCOL/ADDRESS"
    address = re.split(r"[?#]", rest)[0]  # what comes before the first ? or #
    if protocol == "unixsock-stream":
        return None if address.strip() else "has no socket path"
    if protocol not in _HOST_PORT_PROTOCOLS:
        return f"has an unknown protocol ({protocol!r})"
    m = _HOST_PORT.match(address)
    if m is None:
        return "has no HOST:PORT address"
    if not 1 <= int(m["port"]) <= 65535:
        return f"has a port out of range ({m['port']})"
    return None


def parse_yaml(text: str) -> Any:
    """Parse YAML text with :class:`_Loader`."""
    return yaml.load(text, Loader=_Loader)  # _Loader is a SafeLoader


def read_text(path: str | Path, what: str = "a readable UTF-8 text file") -> str:
    """The text of ``path`` decoded as UTF-8.

    Raises :class:`ConfigError` naming the file when it cannot be read (missing, a
    directory, no permission) or is not UTF-8 (with the byte offset of the first bad
    byte, counted from 0, and its line); ``what`` is the ``accepted`` part of the error.
    """
    p = Path(path)
    if p.is_dir():
        raise ConfigError(str(p), NO_VALUE, what, "is a directory")
    try:
        data = p.read_bytes()
    except OSError as e:
        raise ConfigError(str(p), NO_VALUE, what, f"cannot be read ({e.strerror or e})") from None
    try:
        return data.decode()  # UTF-8: the default of bytes.decode
    except UnicodeDecodeError as e:
        line = data[: e.start].count(b"\n") + 1
        raise ConfigError(
            str(p),
            NO_VALUE,
            what,
            f"is not UTF-8 at byte {e.start} (line {line}: 0x{data[e.start]:02x})",
        ) from None


def _yaml_problem(e: yaml.YAMLError) -> str:
    """One line for a YAML error: what is wrong and where (line, column from 1)."""
    if isinstance(e, yaml.MarkedYAMLError) and e.problem_mark is not None:
        m = e.problem_mark
        return f"{e.problem or e.context} at line {m.line + 1}, column {m.column + 1}"
    return " ".join(str(e).split())


def load_yaml(path: str | Path, cls: type[T]) -> T:
    """Read ``path`` and build ``cls`` from it.

    Every problem is a :class:`ConfigError` naming the file: cannot be read, is a
    directory, not UTF-8 (byte offset), not YAML (line and column), empty, and then the key
    path, value and accepted range of the first bad value.
    """
    p = Path(path)
    text = read_text(p, "a readable UTF-8 YAML file")
    try:
        data = parse_yaml(text)
    except yaml.YAMLError as e:
        raise ConfigError(str(p), NO_VALUE, "a YAML mapping", f"is not YAML ({_yaml_problem(e)})") from None
    except RecursionError:
        raise ConfigError(str(p), NO_VALUE, "a YAML mapping", "is not YAML (nested too deeply)") from None
    if data is None:  # nothing but comments or blanks
        keys = ", ".join(f.name for f in dataclasses.fields(cls))  # type: ignore[arg-type]
        raise ConfigError(str(p), NO_VALUE, f"a YAML mapping with keys {keys}", "is empty")
    try:
        return build(cls, data)
    except ConfigError as e:
        where = f"{p.name}: {e.path}" if e.path else p.name
        raise ConfigError(where, e.value, e.accepted, e.problem) from None

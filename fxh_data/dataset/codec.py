"""The JSON codec of fxh's typed records: a record's JSON is its dataclass fields. ``encode``
writes them and ``decode_record`` reads them (``Record.to_json`` / ``from_json``), both driven by
the field types, so each field is named once. ``from_json`` trusts nothing: a missing, mistyped
or unknown field raises ``DatasetError`` naming the record and the field, in one line.
"""

from __future__ import annotations

import dataclasses
import functools
import types
import typing
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar, TypeVar

from fxh_data.corpora import SequenceId
from fxh_data.errors import DatasetError

R = TypeVar("R")

# --- the codec: JSON from and into the dataclass fields ---------------------------------------
# Field metadata: OMITTED leaves a None value out of the JSON (and reads a missing field as None);
# FLAT writes a nested record's fields into its parent's object; CHOICES lists a text's values;
# LOCAL marks a field that is no JSON (what this process knows of the record: never written or read).
OMITTED, FLAT, CHOICES, LOCAL = "omitted", "flat", "choices", "local"
# Fields of records defined elsewhere that are left out when None, as if marked OMITTED
_OMITTED_ELSEWHERE = {(SequenceId, "identity")}


class Absent:
    """The value of a field a manifest written before it existed lacks (``ABSENT``): it tells
    "not recorded" from a recorded null, and is left out when written."""

    def __repr__(self) -> str:
        return "ABSENT"

    def __reduce__(self) -> str:
        return "ABSENT"  # pickled by name: ``is ABSENT`` holds in the process that unpickles it


ABSENT = Absent()

_JSON_TYPES = {bool: "a boolean", int: "an integer", float: "a number", str: "a string", list: "an array",
               dict: "an object", type(None): "null"}
_SCALARS: dict[type, tuple[Callable[[object], bool], str]] = {
    int: (lambda v: isinstance(v, int) and not isinstance(v, bool), "an integer"),
    # a number is kept as given (an int stays an int): re-serialising gives the same bytes
    float: (lambda v: isinstance(v, (int, float)) and not isinstance(v, bool), "a number"),
    str: (lambda v: isinstance(v, str), "a string"),
    bool: (lambda v: isinstance(v, bool), "a boolean"),
    dict: (lambda v: isinstance(v, dict), "an object"),  # an open object of the schema, kept as JSON
}
_PLURAL = {"an integer": "integers", "a number": "numbers", "a string": "strings", "a boolean": "booleans"}

# A decoder: (JSON value, the record's name, the field's name) → the field's value, or DatasetError.
Decoder = Callable[[object, str, str], Any]


def _json_type(value: object) -> str:
    return _JSON_TYPES.get(type(value), type(value).__name__)


def _at(what: str, problem: str) -> DatasetError:
    """DatasetError: ``problem`` of the record ``what`` ('' for a top-level record named by the caller)."""
    return DatasetError(f"{what}: {problem}" if what else problem)


def _inner(what: str, name: str) -> str:
    return f"{what}.{name}" if what else name


def _wrong(value: object, what: str, name: str, expected: str) -> DatasetError:
    return _at(what, f"field {name!r} is {_json_type(value)}, expected {expected}")


@functools.cache
def _decoder(tp: Any) -> Decoder:
    """The decoder of a field of type ``tp`` (int, float, str, bool, dict, X | None, a tuple or
    list of X, dict[str, X], a dataclass)."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        (inner,) = [a for a in args if a not in (type(None), Absent)]
        decode = _decoder(inner)
        return lambda v, what, name: None if v is None else decode(v, what, name)
    if dataclasses.is_dataclass(tp):
        return lambda v, what, name: decode_record(tp, v, _inner(what, name))
    if tp in _SCALARS:
        ok, expected = _SCALARS[tp]

        def scalar(v: object, what: str, name: str) -> Any:
            if not ok(v):
                raise _wrong(v, what, name, expected)
            return v
        return scalar
    if origin in (tuple, list):
        item = args[0] if args else Any
        length = len(args) if origin is tuple and args and args[-1] is not Ellipsis else None
        if item in _SCALARS:  # checked whole: "an array of 2 integers"
            ok, one = _SCALARS[item]
            expected = f"an array of {_PLURAL[one]}" if length is None else f"an array of {length} {_PLURAL[one]}"

            def scalars(v: object, what: str, name: str) -> Any:
                if not (isinstance(v, list) and all(map(ok, v)) and (length is None or len(v) == length)):
                    raise _wrong(v, what, name, expected)
                return origin(v)
            return scalars
        decode_item = _decoder(item)

        def items(v: object, what: str, name: str) -> Any:
            if not isinstance(v, list):
                raise _wrong(v, what, name, "an array")
            return origin(decode_item(x, what, f"{name}[{i}]") for i, x in enumerate(v))
        return items
    if origin is dict:
        decode_value = _decoder(args[1])

        def mapping(v: object, what: str, name: str) -> dict:
            if not isinstance(v, dict):
                raise _wrong(v, what, name, "an object")
            return {k: decode_value(x, _inner(what, name), k) for k, x in v.items()}
        return mapping
    raise TypeError(f"no JSON decoder for {tp!r}")


@dataclass(frozen=True)
class _Field:
    name: str
    decode: Decoder
    absent: Any  # the value a missing field reads as; _REQUIRED for none
    flat: type | None  # the record whose fields are written into the parent's object
    choices: tuple[str, ...] | None
    omitted: bool


_REQUIRED = object()


@functools.cache
def _fields(cls: type) -> tuple[tuple[_Field, ...], frozenset[str]]:
    """``cls``'s fields as the codec reads them, and every JSON field name its object may hold."""
    hints = typing.get_type_hints(cls)
    out, names = [], set()
    for f in dataclasses.fields(cls):
        if f.metadata.get(LOCAL):
            continue
        flat = hints[f.name] if f.metadata.get(FLAT) else None
        names.update(_fields(flat)[1] if flat else (f.name,))
        absent = f.default if f.default is None or f.default is ABSENT else _REQUIRED
        omitted = bool(f.metadata.get(OMITTED)) or (cls, f.name) in _OMITTED_ELSEWHERE
        out.append(_Field(f.name, _decoder(hints[f.name]), absent, flat, f.metadata.get(CHOICES), omitted))
    return tuple(out), frozenset(names)


def decode_record(cls: type[R], obj: object, what: str, outer: bool = True) -> R:
    """The dataclass ``cls`` read from the JSON object ``obj``: DatasetError (one line naming
    ``what`` and the field) for a missing, mistyped or unknown field. ``outer=False``: the fields
    of a FLAT record, which share their object with the parent's."""
    if not isinstance(obj, dict):
        raise _at(what, f"{_json_type(obj)}, expected an object")
    fields, names = _fields(cls)
    values = {}
    for f in fields:
        if f.flat is not None:
            values[f.name] = decode_record(f.flat, obj, what, outer=False)
        elif f.name not in obj:
            if f.absent is _REQUIRED:
                raise _at(what, f"field {f.name!r} is missing")
            values[f.name] = f.absent
        else:
            value = values[f.name] = f.decode(obj[f.name], what, f.name)
            if f.choices is not None and value not in f.choices:
                raise _at(what, f"field {f.name!r} is {value!r}, expected one of {', '.join(f.choices)}")
    if outer:
        unknown = next((k for k in obj if k not in names), None)
        if unknown is not None:
            raise _at(what, f"unknown field {unknown!r}")
    record = cls(**values)
    if isinstance(record, Record):
        record.check(what)
    return record


def encode(value: object) -> Any:
    """``value`` as JSON: a dataclass as an object of its fields (OMITTED ones left out when None,
    ABSENT ones always), tuples as arrays."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        out: dict = {}
        for f in _fields(type(value))[0]:
            v = getattr(value, f.name)
            if v is ABSENT or (v is None and f.omitted):
                continue
            if f.flat is not None:
                out.update(encode(v))
            else:
                out[f.name] = encode(v)
        return out
    if isinstance(value, (list, tuple)):
        return [encode(v) for v in value]
    if isinstance(value, dict):
        return {k: encode(v) for k, v in value.items()}
    return value


class Record:
    """A record with a JSON codec derived from its dataclass fields (``encode``,
    ``decode_record``); ``what`` (a class keyword) names it in messages by default."""

    _what: ClassVar[str] = "record"

    def __init_subclass__(cls, what: str | None = None, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if what is not None:
            cls._what = what

    def to_json(self) -> dict:
        return encode(self)

    @classmethod
    def from_json(cls: type[R], obj: object, what: str | None = None) -> R:
        return decode_record(cls, obj, cls._what if what is None else what)

    def check(self, what: str) -> None:
        """What the fields' types do not say (a subclass may refuse a combination here)."""

"""A serialized FMU state as data only: a checked header, then JSON (no pickle, nothing to run).

    data = encode_state(tree, guid, digest)           # bytes, fmi2SerializeFMUstate's
    tree = decode_state(data, guid, digest)           # StateDataError unless it is ours

Layout (UTF-8 text lines, then the body)::

    biped-cosim FMU state            the magic line
    3                                STATE_FORMAT
    {GUID}                           the FMU's GUID (modelDescription.xml)
    <sha256>                         the FMU's port-table digest
    <n>                              the body's length in bytes
    <body>                           JSON of the tree, n bytes

The header is read and checked (magic, format, GUID, digest, length) before any of the body is
decoded; the body is then read with `json.loads` only, and its tagged objects are turned back
into values by the rules below. Nothing in a state names code to run: a dataclass is rebuilt
only as a class of this FMU's own package that is already imported (sys.modules), by setting
its declared fields (its __init__ and __post_init__ do not run).

=========================  ==================================================================
value                      JSON
=========================  ==================================================================
None, bool, int, str       themselves; float: a number (NaN and infinities as JSON's NaN,
                           Infinity: Python's json writes and reads them, exactly)
list                       a list
tuple                      {"$tuple": [...]}
dict                       {"$dict": [[key, value], ...]} (keys of any type above)
bytes                      {"$bytes": base64}
numpy array                {"$array": [dtype, shape, base64 of its C-order bytes]} (bool,
                           integer, float and complex dtypes only)
numpy scalar               {"$scalar": [dtype, base64]}
dataclass instance         {"$dataclass": ["module.path:Class", {field: value}]}, the module
                           path relative to the package root
=========================  ==================================================================
"""

from __future__ import annotations

import base64
import binascii
import dataclasses
import json
import math
import sys
from typing import Any

import numpy as np

MAGIC = "biped-cosim FMU state"
STATE_FORMAT = 3
#: numpy dtype kinds a state may hold: bool, signed and unsigned integers, floats, complex
ARRAY_KINDS = "biufc"
_ROOT = __name__.split(".")[0]  # "biped_cosim", or the FMU's own package name in an FMU


class StateDataError(ValueError):
    """The bytes are not a state of this FMU, or a value cannot be written as data."""


# -- encoding -----------------------------------------------------------------------------------
def encode_state(tree: Any, guid: str, digest: str) -> bytes:
    """The state bytes of `tree` (see the module docstring) for the FMU of `guid` and `digest`."""
    body = json.dumps(_encode(tree, "state"), separators=(",", ":")).encode("utf-8")
    header = f"{MAGIC}\n{STATE_FORMAT}\n{guid}\n{digest}\n{len(body)}\n".encode("utf-8")
    return header + body


def _encode(value: Any, where: str) -> Any:
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, int) and not isinstance(value, np.integer):
        return int(value)
    if isinstance(value, float) and not isinstance(value, np.floating):
        return float(value)
    if isinstance(value, list):
        return [_encode(item, f"{where}[{i}]") for i, item in enumerate(value)]
    if isinstance(value, tuple) and not hasattr(value, "_fields"):
        return {"$tuple": [_encode(item, f"{where}[{i}]") for i, item in enumerate(value)]}
    if isinstance(value, dict):
        return {"$dict": [[_encode(key, f"{where} key"), _encode(item, f"{where}[{key!r}]")]
                          for key, item in value.items()]}
    if isinstance(value, bytes):
        return {"$bytes": base64.b64encode(value).decode("ascii")}
    if isinstance(value, np.ndarray):
        if value.dtype.kind not in ARRAY_KINDS:
            raise StateDataError(f"{where}: a numpy array of dtype {value.dtype} is not plain "
                                 f"data (only dtype kinds {ARRAY_KINDS!r})")
        array = np.ascontiguousarray(value)
        return {"$array": [array.dtype.str, list(array.shape),
                           base64.b64encode(array.tobytes()).decode("ascii")]}
    if isinstance(value, np.generic) and value.dtype.kind in ARRAY_KINDS:
        return {"$scalar": [value.dtype.str, base64.b64encode(value.tobytes()).decode("ascii")]}
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        cls = type(value)
        module = cls.__module__
        if module.split(".")[0] != _ROOT or "<" in cls.__qualname__:
            raise StateDataError(f"{where}: a {module}.{cls.__qualname__} is not one of this "
                                 f"package's ({_ROOT}) dataclasses")
        fields = {f.name: _encode(getattr(value, f.name), f"{where}.{f.name}")
                  for f in dataclasses.fields(value)}
        return {"$dataclass": [f"{module[len(_ROOT) + 1:]}:{cls.__qualname__}", fields]}
    raise StateDataError(f"{where}: a {type(value).__module__}.{type(value).__qualname__} is not "
                         "plain data (None, bool, int, float, str, bytes, list, tuple, dict, "
                         "numpy arrays and scalars, this package's dataclasses)")


# -- decoding -----------------------------------------------------------------------------------
def decode_state(data: bytes, guid: str, digest: str) -> Any:
    """The tree of state bytes made by `encode_state` for this FMU (`guid`, `digest`); a
    StateDataError says why not. The header is checked before the body is decoded."""
    data = bytes(data)
    lines = data.split(b"\n", 5)
    if len(lines) < 6 or lines[0] != MAGIC.encode("ascii"):
        raise StateDataError("not a biped-cosim FMU state (no header; states of format 2 and "
                             "earlier were pickles and are not read any more)")
    if lines[1] != str(STATE_FORMAT).encode("ascii"):
        raise StateDataError(f"an FMU state of format {lines[1][:20]!r}, this FMU reads format "
                             f"{STATE_FORMAT}")
    if lines[2] != guid.encode("utf-8"):
        raise StateDataError(f"an FMU state of the FMU with GUID {lines[2][:60]!r}, not of this "
                             f"FMU ({guid})")
    if lines[3] != digest.encode("ascii"):
        raise StateDataError("an FMU state made with another port table (digest "
                             f"{lines[3][:64]!r}, this FMU's is {digest})")
    body = lines[5]
    if not lines[4].isdigit() or int(lines[4]) != len(body):
        raise StateDataError(f"the state's body is {len(body)} bytes, its header says "
                             f"{lines[4][:20]!r}: a truncated or altered state")
    try:
        tree = json.loads(body.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as error:
        raise StateDataError(f"the state's body is not JSON: {error}") from None
    return _decode(tree, "state")


def _decode(value: Any, where: str) -> Any:
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, list):
        return [_decode(item, f"{where}[{i}]") for i, item in enumerate(value)]
    if not (isinstance(value, dict) and len(value) == 1):
        raise StateDataError(f"{where}: {type(value).__name__} is not a value of a state")
    (tag, content), = value.items()
    try:
        if tag == "$tuple":
            return tuple(_decode(item, f"{where}[{i}]") for i, item in enumerate(_list(content)))
        if tag == "$dict":
            pairs = [_list(pair) for pair in _list(content)]
            if any(len(pair) != 2 for pair in pairs):
                raise StateDataError(f"{where}: a $dict entry is not a [key, value] pair")
            return {_decode(k, f"{where} key"): _decode(v, f"{where}[{k!r}]") for k, v in pairs}
        if tag == "$bytes":
            return base64.b64decode(_text(content), validate=True)
        if tag == "$array":
            dtype_text, shape, payload = _list(content)
            dtype = _dtype(dtype_text, where)
            shape = tuple(_list(shape))
            if not all(isinstance(n, int) and not isinstance(n, bool) and n >= 0 for n in shape):
                raise StateDataError(f"{where}: the array shape {shape!r} is not one")
            raw = base64.b64decode(_text(payload), validate=True)
            if len(raw) != math.prod(shape) * dtype.itemsize:
                raise StateDataError(f"{where}: {len(raw)} bytes do not fill an array of "
                                     f"shape {shape} and dtype {dtype}")
            return np.frombuffer(raw, dtype=dtype).reshape(shape).copy()
        if tag == "$scalar":
            dtype_text, payload = _list(content)
            dtype = _dtype(dtype_text, where)
            raw = base64.b64decode(_text(payload), validate=True)
            if len(raw) != dtype.itemsize:
                raise StateDataError(f"{where}: {len(raw)} bytes are not one {dtype}")
            return np.frombuffer(raw, dtype=dtype)[0]
        if tag == "$dataclass":
            name, fields = _list(content)
            return _dataclass(_text(name), fields, where)
    except (TypeError, ValueError, binascii.Error) as error:
        if isinstance(error, StateDataError):
            raise
        raise StateDataError(f"{where}: a malformed {tag}: {error}") from None
    raise StateDataError(f"{where}: {tag!r} is not a tag of a state")


def _list(value: Any) -> list:
    if not isinstance(value, list):
        raise StateDataError(f"expected a JSON list, got {type(value).__name__}")
    return value


def _text(value: Any) -> str:
    if not isinstance(value, str):
        raise StateDataError(f"expected a JSON string, got {type(value).__name__}")
    return value


def _dtype(text: Any, where: str) -> np.dtype:
    dtype = np.dtype(_text(text))
    if dtype.kind not in ARRAY_KINDS or dtype.fields is not None or dtype.subdtype is not None:
        raise StateDataError(f"{where}: dtype {text!r} is not plain data")
    return dtype


def _dataclass(name: str, fields: Any, where: str) -> Any:
    """An instance of this package's dataclass `name` ("module.path:Class", already imported)
    with exactly its declared fields set; no constructor runs."""
    module_name, _, qualname = name.partition(":")
    module = sys.modules.get(f"{_ROOT}.{module_name}")
    cls = module
    for part in qualname.split(".") if module is not None and qualname else ():
        cls = getattr(cls, part, None)
    if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
        raise StateDataError(f"{where}: {name!r} is not a dataclass of this package")
    if not isinstance(fields, dict):
        raise StateDataError(f"{where}: the fields of {name} are not a JSON object")
    declared = [f.name for f in dataclasses.fields(cls)]
    if sorted(fields) != sorted(declared):
        raise StateDataError(f"{where}: {name} has the fields {declared}, the state gives "
                             f"{sorted(fields)}")
    instance = object.__new__(cls)
    for field_name in declared:
        object.__setattr__(instance, field_name, _decode(fields[field_name],
                                                         f"{where}.{field_name}"))
    return instance

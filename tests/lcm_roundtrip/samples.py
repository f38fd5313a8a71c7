"""One message of every tiltmap_lcm type with non-trivial values, built from the lcm-gen Python
classes themselves (__slots__, __typenames__, __dimensions__), so a type added to lcmtypes/ gets a
sample without anyone writing one.  Values are distinct per field and element, use the whole
range of each integer width, non-ASCII strings, nested types, and variable and fixed arrays."""
from __future__ import annotations

import importlib
import math
import pkgutil
import struct
import zlib

import tiltmap_lcm

INT_RANGE = {"int8_t": 8, "int16_t": 16, "int32_t": 32, "int64_t": 64}


def lcm_types() -> dict[str, type]:
    """Every generated type of the package, by name."""
    out = {}
    for info in pkgutil.iter_modules(tiltmap_lcm.__path__):
        module = importlib.import_module(f"tiltmap_lcm.{info.name}")
        cls = getattr(module, info.name, None)
        if cls is not None and hasattr(cls, "_get_packed_fingerprint"):
            out[info.name] = cls
    return out


def _seed(*parts) -> int:
    return zlib.crc32("/".join(map(str, parts)).encode())


def _int(bits: int, k: int) -> int:
    """Spread over the signed range of the width, including negatives and the extremes."""
    lo, hi = -(1 << (bits - 1)), (1 << (bits - 1)) - 1
    special = [lo, hi, -1, 0, 1]
    if k % 7 < len(special) and k % 3 == 0:
        return special[k % 7]
    return lo + (k * 2654435761 + 12345) % (hi - lo + 1)


def _f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def _scalar(typename: str, k: int, depth: int, sizes: dict[str, int]):
    if typename in INT_RANGE:
        return _int(INT_RANGE[typename], k)
    if typename == "double":
        return math.pi * (k % 1000 - 500) / 7.0 + 1e-9 * k
    if typename == "float":
        return _f32(math.e * (k % 1000 - 500) / 3.0)
    if typename == "boolean":
        return k % 3 != 0
    if typename == "string":
        return f"s{k % 97}-ñü-Ω-{'x' * (k % 5)}"
    if typename == "byte":
        return k % 256
    if typename.startswith("tiltmap_lcm."):
        return sample(lcm_types()[typename.split(".", 1)[1]], k, depth + 1)
    raise TypeError(f"samples: no sample for LCM type {typename!r}")


def sample(cls: type, seed: int = 0, depth: int = 0, length: int | None = None):
    """A message of `cls`; variable arrays get 2..6 elements (or `length`)."""
    msg = cls()
    slots, typenames, dims = cls.__slots__, cls.__typenames__, cls.__dimensions__
    length_fields = {d for ds in dims if ds for d in ds if isinstance(d, str)}
    sizes = {name: (length if length is not None else 2 + _seed(cls.__name__, name, seed) % 5)
             for name in length_fields}
    if depth > 0:  # keep nested samples small
        sizes = {k: min(v, 2) for k, v in sizes.items()}
    for i, (name, typename, ds) in enumerate(zip(slots, typenames, dims)):
        base = _seed(cls.__name__, name, seed)
        if name in sizes:
            setattr(msg, name, sizes[name])
            continue
        if not ds:
            setattr(msg, name, _scalar(typename, base, depth, sizes))
            continue
        shape = [sizes[d] if isinstance(d, str) else int(d) for d in ds]

        def build(level: int, offset: int):
            n = shape[level]
            if level == len(shape) - 1:
                items = [_scalar(typename, offset + j * 31 + 1, depth, sizes) for j in range(n)]
                return bytes(items) if typename == "byte" else items
            return [build(level + 1, offset + j * 1009) for j in range(n)]

        setattr(msg, name, build(0, base))
    return msg

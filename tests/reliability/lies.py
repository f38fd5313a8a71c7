"""Messages that decode but lie, messages whose lengths disagree, and raw garbage, for any
tiltmap_lcm type (generic: walks the generated Python type's __slots__ / __typenames__ /
__dimensions__), used by tests/test_fuzz_services.py and tools/reliability_report.py.

    gen = Liar(seed)
    gen.decodable(point_cloud_t)   -> bytes: counts agree with arrays, values lie (NaN, Inf,
                                      negative, huge, far outside the grid, time going backwards)
    gen.disagreeing(point_cloud_t) -> bytes: a valid encoding with 32-bit words overwritten by lying
                                      counts / lengths (negative, INT32_MAX, off by one...)
    gen.garbage(point_cloud_t)     -> bytes: random bytes, behind the right fingerprint or not
"""
from __future__ import annotations

import math
import random
import struct

INT_LIES = [0, 1, -1, 2, -2, 7, 682, 2**31 - 1, -2**31, 2**15 - 1, -2**15, 2**16, 10**6]
INT64_LIES = INT_LIES + [2**63 - 1, -2**63, 10**15, -10**15]
FLOAT_LIES = [0.0, -0.0, 1.0, -1.0, float("nan"), float("inf"), float("-inf"), 1e30, -1e30,
              1e6, -1e6, 3.4e38, 1e-45, 1e-30, 0.05, -0.05]
WORD_LIES = [0, 1, 2, 0x10, 0x2AA, 0x7FFFFFFF, 0x80000000, 0xFFFFFFFF, 0xFFFFFFFE, 0x10000,
             0x7FC00000, 0x7F800000, 0xFF800000, 0x100000]


def _clamp(v, bits):
    lo, hi = -(1 << (bits - 1)), (1 << (bits - 1)) - 1
    return max(lo, min(hi, v))


class Liar:
    def __init__(self, seed: int = 0, max_len: int = 40, huge_len: int = 4000):
        self.r = random.Random(seed)
        self.max_len = max_len
        self.huge_len = huge_len

    # -------------------------------------------------------------- scalar values
    def scalar(self, typename: str, name: str):
        r = self.r
        if typename in ("float", "double"):
            if r.random() < 0.5:
                return r.choice(FLOAT_LIES)
            return r.uniform(-1e4, 1e4) if r.random() < 0.3 else r.uniform(-10, 10)
        if typename == "boolean":
            return r.random() < 0.5
        if typename == "string":
            return r.choice(["", "x" * r.randint(0, 300), "../../etc/passwd", "$(reboot)", "sync",
                             "\u00e9\u00e8", "a\x00b"])
        bits = {"int8_t": 8, "byte": 8, "int16_t": 16, "int32_t": 32, "int64_t": 64}[typename]
        if typename == "byte":
            return r.randrange(256)
        pool = INT64_LIES if bits == 64 else INT_LIES
        v = r.choice(pool) if r.random() < 0.6 else r.randint(-1000, 1000)
        return _clamp(v, bits)

    # -------------------------------------------------------------- whole messages
    def message(self, cls, depth: int = 0):
        """An instance whose counts agree with its arrays and whose values lie."""
        m = cls()
        counts: dict[str, int] = {}
        dims_of = dict(zip(cls.__slots__, cls.__dimensions__))
        # the names used as a dimension are counts: choose them first
        count_names = {d for dims in cls.__dimensions__ if dims for d in dims if isinstance(d, str)}
        for name in count_names:
            r = self.r.random()
            n = (self.r.randint(self.max_len, self.huge_len) if r < 0.08 and depth == 0 else
                 0 if r < 0.25 else self.r.randint(1, self.max_len))
            counts[name] = n
            setattr(m, name, n)
        for name, typename, dims in zip(cls.__slots__, cls.__typenames__, cls.__dimensions__):
            if name in count_names:
                continue
            if dims is None:
                setattr(m, name, self._value(typename, name, depth))
            else:
                setattr(m, name, self._array(typename, name, dims, counts, depth))
        return m

    def _value(self, typename, name, depth):
        if "." in typename:
            return self.message(_resolve(typename), depth + 1)
        return self.scalar(typename, name)

    def _array(self, typename, name, dims, counts, depth):
        d0 = dims[0]
        n = counts[d0] if isinstance(d0, str) else int(d0)
        rest = dims[1:]
        if typename == "byte" and not rest:
            return bytes(self.r.randrange(256) for _ in range(n)) if n < 4096 else \
                self.r.randbytes(n)
        if not rest:
            return [self._value(typename, name, depth) for _ in range(n)]
        return [self._array(typename, name, rest, counts, depth) for _ in range(n)]

    def decodable(self, cls) -> bytes:
        return self.message(cls).encode()

    def disagreeing(self, cls) -> bytes:
        """A valid encoding (small arrays) whose 32-bit words are overwritten by lying lengths."""
        saved, self.huge_len = self.huge_len, self.max_len
        try:
            b = bytearray(self.message(cls).encode())
        finally:
            self.huge_len = saved
        for _ in range(self.r.randint(1, 3)):
            if len(b) < 12:
                break
            at = self.r.randrange(8, len(b) - 3)
            b[at:at + 4] = struct.pack(">I", self.r.choice(WORD_LIES))
        if self.r.random() < 0.3:
            b = b[:self.r.randrange(8, len(b) + 1)]           # truncated
        elif self.r.random() < 0.3:
            b += self.r.randbytes(self.r.randint(1, 64))      # trailing bytes
        return bytes(b)

    def garbage(self, cls) -> bytes:
        n = self.r.randint(0, 300)
        body = self.r.randbytes(n)
        if self.r.random() < 0.7:
            return cls._get_packed_fingerprint() + body
        return body


def _resolve(typename: str):
    import importlib
    mod, _, name = typename.rpartition(".")
    return getattr(importlib.import_module(mod), name)


def _one_element(cls, name):
    i = cls.__slots__.index(name)
    typename, dims = cls.__typenames__[i], cls.__dimensions__[i]

    def elem():
        if "." in typename:
            return _resolve(typename)()
        return {"string": "", "boolean": False, "float": 0.0, "double": 0.0}.get(typename, 0)

    def build(ds):
        if not ds:
            return elem()
        n = 1 if isinstance(ds[0], str) else int(ds[0])
        return [build(ds[1:]) for _ in range(n)]

    if typename == "byte" and len(dims) == 1:
        return b"\x00"
    return build(dims)


def lengths_disagree(cls, count_field: str, value: int) -> bytes:
    """An encoding of `cls` (defaults elsewhere, the arrays that `count_field` sizes empty) whose
    int32 count `count_field` says `value`: e.g. npoints = 2^30 - 1 with no points behind it."""
    empty, one = cls(), cls()
    setattr(empty, count_field, 0)
    setattr(one, count_field, 1)
    for name, dims in zip(cls.__slots__, cls.__dimensions__):
        if dims and dims[0] == count_field:
            setattr(one, name, _one_element(cls, name))
    a, b = empty.encode(), one.encode()
    k = next(i for i in range(min(len(a), len(b))) if a[i] != b[i])   # the count's low byte
    start = k - 3
    assert a[start:start + 4] == b"\0\0\0\0"
    return a[:start] + struct.pack(">i", value) + a[start + 4:]


def finite(x: float) -> bool:
    return math.isfinite(x)

"""Messages that decode but lie, messages whose lengths disagree, and raw garbage, for any
tiltmap_lcm type (generic: walks the generated Python type's __slots__ / __typenames__ /
__dimensions__), used by tests/system/test_fuzz_services.py and tools/reliability_report.py.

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


# ------------------------------------------------------------------------------ semantic lies
def _block_body(n=4, ni=8, nj=8, cell=0.05, far=0.0, ci=None, cj=None, height=0.0, ncells=None):
    from tiltmap_lcm import mls_block_list_t
    b = mls_block_list_t()
    b.cell_size_m, b.origin_x_m, b.origin_y_m = cell, 0.0, 0.0
    b.min_i = b.min_j = 0
    b.ni, b.nj = ni, nj
    b.nblocks = n
    b.cell_i = [ci if ci is not None else k % max(ni, 1) for k in range(n)]
    b.cell_j = [cj if cj is not None else k // max(ni, 1) for k in range(n)]
    b.x = [far + 0.01 * k for k in range(n)]
    b.y = [far + 0.02 for _ in range(n)]
    b.z = [0.0] * n
    b.variance = [1e-4] * n
    b.height = [height] * n
    b.hits = [3] * n
    b.kind = [1 if height > 0 else 0] * n
    b.flags = [0] * n
    b.ncells = 0 if ncells is None else ncells
    b.observed_z_min = [0.0] * b.ncells
    b.observed_z_max = [1.0] * b.ncells
    return b


def semantic(cls, k: int):
    """Hand-made lies for the types the services subscribe: plausible messages with one field
    that lies (so that they pass superficial checks).  Returns bytes, or None when there is no
    k-th lie for this type."""
    import zlib
    from tiltmap_lcm import (laser_scan_t, mls_request_t, mls_snapshot_t, nav_grid_t, point_cloud_t,
                             pose2d_t, projection_params_t, ptu_command_t, ptu_motion_t, ptu_state_t,
                             sweep_request_t, sweep_status_t)
    nan, inf = float("nan"), float("inf")
    now = 1_700_000_000_000_000
    if cls is laser_scan_t:
        lies = [dict(), dict(scan_period_s=0.0), dict(scan_period_s=nan), dict(cluster=0), dict(cluster=-3),
                dict(first_step=700, last_step=44), dict(scan_start_utime=now - 10**12),   # far in the past
                dict(scan_start_utime=now + 10**12), dict(seq=-1), dict(ranges=[-5] * 682),
                dict(ranges=[2**31 - 1] * 682), dict(first_step=-100, last_step=581),
                dict(utime=0, scan_start_utime=0), dict(scan_start_utime=now - 5)]       # backwards vs the first
        if k >= len(lies):
            return None
        d = lies[k]
        m = laser_scan_t()
        m.utime = d.get("utime", now)
        m.seq = d.get("seq", 100 + k)
        m.scan_start_utime = d.get("scan_start_utime", now - 100_000 + k)
        m.device_time_ms = m.scan_start_utime // 1000
        m.scan_period_s = d.get("scan_period_s", 0.1)
        m.first_step, m.last_step, m.cluster = d.get("first_step", 44), d.get("last_step", 725), d.get("cluster", 1)
        m.ranges_mm = d.get("ranges", [1500] * 682)
        m.nranges = len(m.ranges_mm)
        return m.encode()
    if cls is ptu_motion_t:
        lies = [dict(speed=0), dict(speed=-100), dict(accel=0), dict(accel=-5), dict(base=10**6),
                dict(res=0.0), dict(res=nan), dict(t0=-1), dict(t0=now + 10**13), dict(axis=7),
                dict(to=10**9), dict(start=-10**6)]
        if k >= len(lies):
            return None
        d = lies[k]
        m = ptu_motion_t()
        m.utime = now
        m.seq = k
        m.axis = d.get("axis", 2)
        m.t0_before_utime = m.t0_after_utime = m.t0_utime = d.get("t0", now)
        m.from_steps, m.to_steps = 0, d.get("to", 500)
        m.speed_steps_s, m.base_speed_steps_s = d.get("speed", 300), d.get("base", 0)
        m.accel_steps_s2, m.start_speed_steps_s = d.get("accel", 2000), d.get("start", 0)
        res = d.get("res", 0.000897)
        m.resolution_rad = res
        m.from_rad, m.to_rad = 0.0, m.to_steps * (res if res == res else 0.0)
        m.speed_rad_s = m.speed_steps_s * 0.000897
        m.base_speed_rad_s = m.base_speed_steps_s * 0.000897
        m.accel_rad_s2 = m.accel_steps_s2 * 0.000897
        m.start_speed_rad_s = m.start_speed_steps_s * 0.000897
        return m.encode()
    if cls is ptu_state_t:
        lies = [dict(res=0.0), dict(res=nan), dict(res=-1e-3), dict(tilt=nan), dict(tilt=1e9),
                dict(utime=0), dict(utime=-now), dict(minmax=(5, -5))]
        if k >= len(lies):
            return None
        d = lies[k]
        m = ptu_state_t()
        m.utime = d.get("utime", now)
        m.connected = True
        m.pan_resolution_rad = m.tilt_resolution_rad = d.get("res", 0.000897)
        m.tilt_rad = d.get("tilt", -0.3)
        m.tilt_steps = 0 if m.tilt_rad != m.tilt_rad or abs(m.tilt_rad) > 1e6 else int(m.tilt_rad / 0.000897)
        m.tilt_min_steps, m.tilt_max_steps = d.get("minmax", (-907, 604))
        return m.encode()
    if cls is sweep_request_t:
        lies = [dict(inc=0.0), dict(inc=-0.01), dict(inc=nan), dict(inc=1e-9), dict(init=nan),
                dict(init=-100.0, end=100.0), dict(pans=[nan]), dict(pans=[1e6]), dict(pans=[0.0] * 5000),
                dict(pans=[]), dict(init=0.2, end=0.2), dict(inc=inf)]
        if k >= len(lies):
            return None
        d = lies[k]
        m = sweep_request_t()
        m.utime, m.request_id, m.sender = now, 9000 + k, "liar"
        m.pans_rad = d.get("pans", [0.0])
        m.npans = len(m.pans_rad)
        m.tilt_init_rad, m.tilt_end_rad = d.get("init", -0.5), d.get("end", 0.2)
        m.tilt_inc_rad = d.get("inc", 0.0087)
        return m.encode()
    if cls is ptu_command_t:
        lies = [dict(kind=1, pan=nan), dict(kind=1, tilt=1e9), dict(kind=3, ps=0.0, ts=0.0),
                dict(kind=3, ps=-1.0, ts=-1.0), dict(kind=4, pan=0.0, tilt=-5.0), dict(kind=99), dict(axes=0),
                dict(kind=5, pan=inf, tilt=inf)]
        if k >= len(lies):
            return None
        d = lies[k]
        m = ptu_command_t()
        m.utime, m.request_id, m.sender = now, 7000 + k, "liar"
        m.kind, m.axes = d.get("kind", 1), d.get("axes", 3)
        m.pan, m.tilt = d.get("pan", 0.0), d.get("tilt", 0.0)
        m.pan_speed_rad_s, m.tilt_speed_rad_s = d.get("ps", 0.5), d.get("ts", 0.5)
        return m.encode()
    if cls is pose2d_t:
        vals = [(nan, 0, 0), (1e30, -1e30, 0), (0, 0, inf), (2.0, 3.0, 1e12)]
        if k >= len(vals):
            return None
        m = pose2d_t()
        m.utime = now if k != 3 else -1
        m.x, m.y, m.theta = vals[k]
        return m.encode()
    if cls is point_cloud_t:
        lies = [dict(far=1e6), dict(far=nan), dict(var=-1.0), dict(var=nan), dict(origin_index=5),
                dict(origin_index=-1), dict(origin=1e7), dict(n=60000), dict(dt=nan), dict(far=-8.0, z=1e4),
                dict(norigins=0)]
        if k >= len(lies):
            return None
        d = lies[k]
        n = d.get("n", 50)
        m = point_cloud_t()
        m.utime, m.scan_seq, m.sweep_id, m.scan_start_utime = now, k, 1, now
        m.source = "liar"
        f = d.get("far", 2.0)
        m.xyz = [[f + 0.001 * i, f, d.get("z", 0.5)] for i in range(n)]
        m.npoints = n
        m.variance = [d.get("var", 1e-4)] * n
        m.dt_s = [d.get("dt", 0.01)] * n
        m.origin_index = [d.get("origin_index", 0)] * n
        no = d.get("norigins", 1)
        m.origins = [[d.get("origin", 2.0), 3.0, 1.0]] * no
        m.norigins = no
        if no == 0 and "origin_index" not in d:
            m.origin_index = [0] * n
        return m.encode()
    if cls is mls_request_t:
        lies = [dict(kind=1, region=(nan, 0, 1, 1)), dict(kind=1, region=(-1e9, -1e9, 1e9, 1e9)),
                dict(kind=1, region=(5, 5, -5, -5)), dict(kind=4, z=nan), dict(kind=4, z=1.0, tol=1e9),
                dict(kind=5, seg=(0, 0, 1e9, 1e9)), dict(kind=5, seg=(nan, 0, 1, 1)),
                dict(kind=6, region=(-1e7, -1e7, 1e7, 1e7)), dict(kind=3), dict(kind=-7), dict(kind=2)]
        if k >= len(lies):
            return None
        d = lies[k]
        m = mls_request_t()
        m.utime, m.request_id, m.sender, m.kind = now, 8000 + k, "../../etc", d["kind"]
        if "region" in d:
            m.has_region = True
            m.min_x, m.min_y, m.max_x, m.max_y = d["region"]
        m.section_z = d.get("z", 0.0)
        m.section_tolerance = d.get("tol", 0.0)
        m.x0, m.y0, m.x1, m.y1 = d.get("seg", (0, 0, 1, 1))
        return m.encode()
    if cls is projection_params_t:
        vals = [(0.0, 0.0), (-1.0, 0.1), (nan, nan), (1e9, 1e9), (0.5, 2.0), (inf, 0.1)]
        if k >= len(vals):
            return None
        m = projection_params_t()
        m.utime = now
        m.robot_size_m, m.step_height_m = vals[k]
        return m.encode()
    if cls is sweep_status_t:
        if k >= 4:
            return None
        m = sweep_status_t()
        m.utime, m.sweep_id, m.state = now, [-1, 2**62, 5, 0][k], [3, 3, 99, -1][k]
        m.progress = [nan, 2.0, -1.0, inf][k]
        return m.encode()
    if cls is mls_snapshot_t:
        bodies = [_block_body(ni=100000, nj=100000, ci=99999, cj=99999),     # a 10^10-cell grid
                  _block_body(ni=0, nj=0), _block_body(cell=1e-9), _block_body(cell=1e6),
                  _block_body(far=1e7), _block_body(ci=-5, cj=-7), _block_body(ci=10**6, cj=10**6),
                  _block_body(height=-1.0), _block_body(height=1e9), _block_body(n=0),
                  _block_body(ni=8, nj=8, ncells=64), _block_body(n=20000, ni=400, nj=400)]
        if k >= len(bodies) + 2:
            return None
        s = mls_snapshot_t()
        s.utime, s.seq, s.sweep_id, s.cell_size_m = now, 500 + k, 1, 0.05
        if k < len(bodies):
            raw = bodies[k].encode()
            s.encoding, s.payload = 1, zlib.compress(raw)
            s.raw_bytes = len(raw)
            s.nblocks = bodies[k].nblocks
        elif k == len(bodies):          # a zlib bomb: 64 MiB of zeros in ~64 kB
            raw = bytes(64 << 20)
            s.encoding, s.payload, s.raw_bytes = 1, zlib.compress(raw, 9), len(raw)
        else:                           # raw_bytes lies
            raw = _block_body().encode()
            s.encoding, s.payload, s.raw_bytes = 1, zlib.compress(raw), 7
        s.nbytes = len(s.payload)
        return s.encode()
    if cls is nav_grid_t:
        if k >= 4:
            return None
        m = nav_grid_t()
        m.utime = now
        m.resolution_m = [0.0, nan, 0.05, 0.05][k]
        m.width, m.height = [(10, 10), (10, 10), (100000, 100000), (-5, 4)][k]
        m.encoding = 0
        m.mrpt_gridmap = b"\x00" * 64
        m.n_mrpt_bytes = 64
        m.classes = b"\x01" * 100
        m.n_class_bytes = 100
        m.counts = [0, 100, 0, 0]
        return m.encode()
    return None


def semantic_all(cls) -> list[bytes]:
    out, k = [], 0
    while True:
        b = semantic(cls, k)
        if b is None:
            return out
        out.append(b)
        k += 1

"""Load driver: POINTS into the map server and LASER_SCAN into sync at multiples of the
device rate (682 readings x 10 Hz), measuring at the receiving end.

    tools/loadgen points --rate-x 1 2 5 10 --seconds 4 [--pid PID] [--url URL]
    tools/loadgen scans  --rate-x 10 --seconds 4 [--pid PID]

It only publishes and listens: the stage under load is started by someone else (a test, the
supervisor) on the same bus; give its pid to sample its memory (/proc/PID/status VmRSS).

Figures per stage (`name: value unit` lines):
- offered and achieved throughput (points/s into the map: snapshot points_inserted growth; for
  sync: POINTS messages and points out),
- latency from publication to the output that reflects it, p50 / p99: for the map server, a
  message of utime u is reflected by the first MLS_SNAPSHOT whose utime (the newest data in it)
  >= u; for sync, the POINTS message whose scan_seq is the scan's seq,
- dropped: messages sent and never reflected (sync: by sequence numbers of the scans; map server:
  its own counters, overload drops and scan_seq gaps (messages it never received), and the bus
  loss seen by a second receiver),
- memory: VmRSS every 0.25 s, first / peak / last and the slope of the second half.
Messages are pre-encoded and only their utime/seq bytes patched, so Python keeps up at 40x.
"""
from __future__ import annotations

import argparse
import math
import select
import struct
import threading
import time
from dataclasses import dataclass, field

import lcm
import numpy as np

DEVICE_POINTS_S = 682 * 10
DEVICE_SCANS_S = 10


def now_us() -> int:
    return int(time.time() * 1e6)


def rss_kb(pid: int | None) -> int:
    if not pid:
        return 0
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


def percentile(values, q: float) -> float:
    if not len(values):
        return float("nan")
    return float(np.percentile(np.asarray(values, dtype=float), q))


def slope_mb_per_min(samples: list[tuple[float, int]]) -> float:
    """Least-squares slope of RSS (MiB/min) over the second half of the samples."""
    half = samples[len(samples) // 2:]
    if len(half) < 3:
        return 0.0
    t = np.array([s[0] for s in half])
    m = np.array([s[1] for s in half]) / 1024.0
    if np.ptp(t) <= 0:
        return 0.0
    return float(np.polyfit(t, m, 1)[0] * 60.0)


class Receiver:
    """Background LCM receiver that timestamps what arrives."""

    def __init__(self, url: str, channels: dict[str, type]):
        self.lc = lcm.LCM(url)
        self.types = channels
        self.got: dict[str, list] = {c: [] for c in channels}
        self._stop = False
        for c in channels:
            self.lc.subscribe(c, self._on)
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.thread.start()

    def _on(self, channel, data):
        t = time.time()
        try:
            typ = self.types[channel]
            if typ is None:     # raw: keep (utime, seq) of the header only, decoding is too slow
                self.got[channel].append((t, struct.unpack(">qq", data[8:24])))
                return
            self.got[channel].append((t, typ.decode(data)))
        except Exception:  # noqa: BLE001 - a foreign message on the channel: ignore
            pass

    def _loop(self):
        fd = self.lc.fileno()
        while not self._stop:
            r, _, _ = select.select([fd], [], [], 0.05)
            if r:
                self.lc.handle()

    def close(self):
        self._stop = True
        self.thread.join(timeout=2)


@dataclass
class StageResult:
    stage: str
    rate_x: float
    offered: float                 # points/s (map) or scans/s (sync)
    achieved: float
    sent: int
    reflected: int
    dropped: int
    p50_ms: float
    p99_ms: float
    rss_first_mb: float
    rss_peak_mb: float
    rss_last_mb: float
    rss_slope_mb_min: float
    extra: dict = field(default_factory=dict)

    def lines(self) -> list[str]:
        p = f"load.{self.stage}.x{self.rate_x:g}"
        unit = "points/s" if self.stage == "mls_map" else "scans/s"
        out = [f"{p}.offered: {self.offered:.0f} {unit}", f"{p}.achieved: {self.achieved:.0f} {unit}",
               f"{p}.sent: {self.sent} messages", f"{p}.dropped: {self.dropped} messages",
               f"{p}.drop_rate: {self.dropped / max(self.sent, 1):.4f} fraction",
               f"{p}.latency_p50: {self.p50_ms:.1f} ms", f"{p}.latency_p99: {self.p99_ms:.1f} ms",
               f"{p}.rss_peak: {self.rss_peak_mb:.1f} MiB", f"{p}.rss_slope: {self.rss_slope_mb_min:.2f} MiB/min"]
        out += [f"{p}.{k}: {v}" for k, v in self.extra.items()]
        return out


# ------------------------------------------------------------------------------- POINTS
def room_cloud(n: int, rng: np.random.Generator, origin=(2.0, 3.0, 1.0), room=(8.0, 6.0, 3.0)):
    """n points on the walls, floor and ceiling of a box room seen from `origin` (a fake scan)."""
    from tiltmap_lcm import point_cloud_t
    az = rng.uniform(-math.pi, math.pi, n)
    el = rng.uniform(-0.8, 0.5, n)
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], axis=1)
    o = np.asarray(origin)
    lim = np.asarray(room)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_hi = np.where(d > 0, (lim - o) / d, np.inf)
        t_lo = np.where(d < 0, (0 - o) / d, np.inf)
    t = np.minimum(t_hi, t_lo).min(axis=1)
    xyz = (o + d * t[:, None]).astype(np.float32)
    m = point_cloud_t()
    m.source = "loadgen"
    m.sweep_id = -1
    m.npoints = n
    m.xyz = xyz.tolist()
    m.variance = [1e-4] * n
    m.dt_s = list(np.linspace(0, 0.07, n, dtype=np.float32))
    m.origin_index = [0] * n
    m.norigins = 1
    m.origins = [list(map(float, o))]
    return m


def _patch(buf: bytes, utime: int, seq: int, scan_start: int | None = None) -> bytes:
    # point_cloud_t / laser_scan_t: fingerprint(8) utime(8) seq(8) [..., scan_start_utime]
    b = bytearray(buf)
    b[8:16] = struct.pack(">q", utime)
    b[16:24] = struct.pack(">q", seq)
    return bytes(b)


def run_points(url: str, rate_x: float, seconds: float, pid: int | None = None,
               channel: str = "POINTS", snapshot_channel: str = "MLS_SNAPSHOT", seed: int = 0,
               counters_of=None) -> StageResult:
    from tiltmap_lcm import mls_snapshot_t
    rng = np.random.default_rng(seed)
    pool = [room_cloud(682, rng).encode() for _ in range(8)]
    rx = Receiver(url, {snapshot_channel: mls_snapshot_t, channel: None})
    pub = lcm.LCM(url)
    rate_msgs = DEVICE_SCANS_S * rate_x
    period = 1.0 / rate_msgs
    sent_utimes: list[int] = []
    rss: list[tuple[float, int]] = []
    c0 = counters_of() if counters_of else {}
    t0 = time.monotonic()
    next_t = t0
    next_rss = t0
    k = 0
    seq0 = int(time.time() * 1000) % 10**9 * 1000
    while True:
        now = time.monotonic()
        if now - t0 >= seconds:
            break
        if now >= next_rss:
            rss.append((now - t0, rss_kb(pid)))
            next_rss += 0.25
        if now < next_t:
            time.sleep(min(next_t - now, 0.002))
            continue
        u = now_us()
        pub.publish(channel, _patch(pool[k % len(pool)], u, seq0 + k))
        sent_utimes.append(u)
        k += 1
        next_t += period
        if next_t < now - 0.5:          # we cannot keep up: do not burst to catch up
            next_t = now
    t_sent = time.monotonic()
    # let the stage drain (and the next periodic snapshots come) for up to 3 s
    while time.monotonic() - t_sent < 3.0:
        snaps = rx.got[snapshot_channel]
        if snaps and snaps[-1][1].utime >= sent_utimes[-1]:
            break
        rss.append((time.monotonic() - t0, rss_kb(pid)))
        time.sleep(0.1)
    time.sleep(0.3)
    rx.close()
    snaps = [(t, m) for t, m in rx.got[snapshot_channel] if m.request_id == 0 or True]
    snap_u = np.array([m.utime for _, m in snaps], dtype=np.int64)
    snap_t = np.array([t for t, _ in snaps])
    lat = []
    reflected = 0
    for u in sent_utimes:
        idx = np.searchsorted(snap_u, u) if len(snap_u) else 0
        # snapshots are in arrival order and their utime is monotone: first with utime >= u
        if len(snap_u) and idx < len(snap_u):
            j = idx if snap_u[idx] >= u else None
            if j is not None:
                lat.append((snap_t[j] - u / 1e6) * 1000.0)
                reflected += 1
    # achieved: points inserted over the load window, from snapshot figures
    ins = [(t, m.points_inserted) for t, m in snaps]
    achieved = 0.0
    if len(ins) >= 2:
        (ta, pa), (tb, pb) = ins[0], ins[-1]
        achieved = (pb - pa) / max(tb - ta, 1e-6)
    seqs = {sq for _, (_, sq) in rx.got[channel] if seq0 <= sq < seq0 + k}
    bus_lost = k - len(seqs)
    c1 = counters_of() if counters_of else {}
    overload = {n: c1.get(n, 0) - c0.get(n, 0)
                for n in ("scans_dropped_overload", "points_dropped_overload", "scans_seq_gaps") if n in c1}
    # what the stage counted as lost: dropped from its queue, or never received (gaps in scan_seq)
    dropped = overload.get("scans_dropped_overload", 0) + overload.get("scans_seq_gaps", 0) + max(bus_lost, 0)
    mb = [r / 1024.0 for _, r in rss if r]
    return StageResult("mls_map", rate_x, rate_msgs * 682, achieved, k, reflected, dropped,
                       percentile(lat, 50), percentile(lat, 99), mb[0] if mb else 0, max(mb) if mb else 0,
                       mb[-1] if mb else 0, slope_mb_per_min(rss),
                       {"bus_lost_at_second_receiver": f"{bus_lost} messages",
                        **{k2: f"{v} count" for k2, v in overload.items()}})


# ------------------------------------------------------------------------------- LASER_SCAN
def run_scans(url: str, rate_x: float, seconds: float, pid: int | None = None, tilt_rad: float = -0.3,
              counters_of=None) -> StageResult:
    """LASER_SCAN at rate_x x 10 Hz into sync, with a PTU at rest (PTU_STATE at 20 Hz) so that
    every scan can be placed; latency = POINTS(scan_seq) arrival - LASER_SCAN publication."""
    from tiltmap_lcm import laser_scan_t, point_cloud_t, ptu_state_t
    rx = Receiver(url, {"POINTS": point_cloud_t})
    pub = lcm.LCM(url)
    res = math.radians(185.1428 / 3600.0)
    st = ptu_state_t()
    st.connected = True
    st.pan_resolution_rad = st.tilt_resolution_rad = res
    st.tilt_steps = st.tilt_target_steps = int(round(tilt_rad / res))
    st.tilt_rad = st.tilt_steps * res
    st.pan_min_steps, st.pan_max_steps, st.tilt_min_steps, st.tilt_max_steps = -3090, 3090, -907, 604
    scan = laser_scan_t()
    scan.first_step, scan.last_step, scan.cluster = 44, 725, 1
    scan.nranges = 682
    rng = np.random.default_rng(1)
    scan.ranges_mm = [int(v) for v in rng.integers(800, 4000, 682)]
    scan.scan_period_s = 0.1
    rate = DEVICE_SCANS_S * rate_x
    period = 1.0 / rate
    sent: dict[int, int] = {}
    rss: list[tuple[float, int]] = []
    c0 = counters_of() if counters_of else {}
    t0 = time.monotonic()
    next_t = next_state = next_rss = t0
    seq = int(time.time()) % 100000 * 10000
    start = now_us()
    k = 0
    # a few states first so that sync knows where the PTU is
    for _ in range(5):
        st.utime = now_us()
        pub.publish("PTU_STATE", st.encode())
        time.sleep(0.05)
    while time.monotonic() - t0 < seconds:
        now = time.monotonic()
        if now >= next_state:
            st.utime = now_us()
            pub.publish("PTU_STATE", st.encode())
            next_state += 0.05
        if now >= next_rss:
            rss.append((now - t0, rss_kb(pid)))
            next_rss += 0.25
        if now < next_t:
            time.sleep(min(next_t - now, 0.002, max(next_state - now, 0)))
            continue
        u = now_us()
        scan.utime = u
        scan.seq = seq + k
        scan.scan_start_utime = max(u - 100_000, start + k * 1000)   # strictly increasing
        scan.device_time_ms = scan.scan_start_utime // 1000
        pub.publish("LASER_SCAN", scan.encode())
        sent[scan.seq] = u
        k += 1
        next_t += period
        if next_t < now - 0.5:
            next_t = now
    t_end = time.monotonic()
    while time.monotonic() - t_end < 2.0:
        st.utime = now_us()
        pub.publish("PTU_STATE", st.encode())
        time.sleep(0.05)
    rx.close()
    lat = []
    out_pts = 0
    got_seqs = set()
    for t, m in rx.got["POINTS"]:
        if m.scan_seq in sent and m.scan_seq not in got_seqs:
            got_seqs.add(m.scan_seq)
            lat.append((t - sent[m.scan_seq] / 1e6) * 1000.0)
            out_pts += m.npoints
    c1 = counters_of() if counters_of else {}
    mb = [r / 1024.0 for _, r in rss if r]
    extra = {f"{n}": f"{c1.get(n, 0) - c0.get(n, 0)} count" for n in c1
             if any(w in n for w in ("overflow", "drop", "reject", "unplaced", "timeout"))}
    extra["points_out_per_s"] = f"{out_pts / seconds:.0f} points/s"
    return StageResult("sync", rate_x, rate, len(got_seqs) / seconds, k, len(got_seqs), k - len(got_seqs),
                       percentile(lat, 50), percentile(lat, 99), mb[0] if mb else 0, max(mb) if mb else 0,
                       mb[-1] if mb else 0, slope_mb_per_min(rss), extra)


def heartbeat_counters(url: str, name: str):
    """A callable returning the latest heartbeat counters of service `name` (background)."""
    from tiltmap_lcm import heartbeat_t
    rx = Receiver(url, {"HEARTBEAT": heartbeat_t})

    def latest() -> dict:
        for _, m in reversed(rx.got["HEARTBEAT"]):
            if m.name == name:
                return dict(zip(m.counter_names, m.counter_values))
        return {}
    latest.receiver = rx  # type: ignore[attr-defined]
    return latest


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="loadgen", description="POINTS / LASER_SCAN load at multiples of "
                                "the device rate (682 points x 10 Hz), measured at the receiver")
    p.add_argument("what", choices=["points", "scans"])
    p.add_argument("--rate-x", type=float, nargs="+", default=[1, 2, 5, 10])
    p.add_argument("--seconds", type=float, default=4.0)
    p.add_argument("--pid", type=int, help="pid of the stage under load (memory)")
    p.add_argument("--name", help="its heartbeat name (overload counters); default mls_map / sync")
    p.add_argument("--url", help="LCM URL (default $LCM_DEFAULT_URL)")
    args = p.parse_args(argv)
    import os
    url = args.url or os.environ.get("LCM_DEFAULT_URL", "udpm://239.255.76.67:7667?ttl=0")
    name = args.name or ("mls_map" if args.what == "points" else "sync")
    cnt = heartbeat_counters(url, name)
    for x in args.rate_x:
        r = (run_points if args.what == "points" else run_scans)(url, x, args.seconds, args.pid, counters_of=cnt)
        print("\n".join(r.lines()), flush=True)
    cnt.receiver.close()
    return 0

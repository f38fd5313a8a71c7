"""The driver's (and so sync's) closed-form model of a PTU move judged by devsim's own physics.

devsim's PTU emulator moves each axis by a time-stepped stepper controller
(tools/tiltmap/devsim/stepper.py) that shares no code with services/ptu_driver/profile.py, the
model the driver puts into every PTU_MOTION and that sync's C++ TiltProfile is tested to equal
(sync_test: 300 mid-move cases to 1e-9).  Here the real PtuDriver class executes sequences of
ptu_command_t against the real PtuEmulator (the driver's own serial code on an in-memory line, one
simulated clock for both, so t0 is exact and nothing but the two models differs).  The tilt that
sync would compute from the PTU_MOTIONs (the latest move with t0 <= t, evaluated from its rad
fields as sync does) is compared with the emulator's true tilt over the whole sequence.

Tolerance: TOL_STEPS = 0.1 step (0.0013 deg).  The unit counts whole steps (0.0129 deg), so a
disagreement below a tenth of one is invisible on it, while any difference in what the controller
does (a brake point, a start speed, a speed change) is tens of steps.  The integration step adds
nothing measurable: the physics integrates each 0.5 ms tick in closed form and solves the
instants at which the controller switches within the tick; where the models agree they do so
to ~1e-9 step, and the trajectory is the same at 0.1, 0.5 and 1 ms ticks (test below).  Rounding
those switches to the tick instead would cost up to (v - vb)·tick, 1.8 steps (0.024 deg) at
60 deg/s, more than the whole test resolution.  A halt is judged at TOL_STEPS + 0.5 step: the
driver describes it as a move to the stop point rounded to a whole step.

Where the closed form does not describe what the controller does, the case is a strict xfail
with the measured error: it documents a defect of profile.py (and of TiltProfile), not of the
test.
"""
from __future__ import annotations

import ast
import math
import re
import threading
from pathlib import Path

import numpy as np
import pytest

from tiltmap import paths
from tiltmap.devsim.ptu import PtuEmulator, PtuModel
from tiltmap.devsim.stepper import StepperAxis
from tiltmap.devsim.testing import ptu_command, tilt_formula
from tiltmap.ptu_driver import driver as driver_mod
from tiltmap.ptu_driver.driver import PtuDriver, PtuParams
from tiltmap.ptu_driver.profile import AxisMove
from tiltmap_lcm import ptu_command_t

DEVSIM = paths.REPO / "tools" / "tiltmap" / "devsim"
RES_DEG = 46.2857 / 3600
RES = math.radians(RES_DEG)
TOL_STEPS = 0.1
TOL_DEG = TOL_STEPS * RES_DEG
HALT_TOL_DEG = (TOL_STEPS + 0.5) * RES_DEG
VB, ACC = 1000, 8000                   # the emulator's factory base speed and acceleration


# ------------------------------------------------------------------ 5. nothing shared
FORBIDDEN = (re.compile(r"(^|\.)ptu_driver\.profile$"), re.compile(r"(^|\.)laser_driver\.timing$"),
             re.compile(r"(^|\.)sync($|\.)"), re.compile(r"(^|\.|_)sync$"))


def imported_modules(path: Path) -> list[str]:
    """Every module a file imports: `import a.b`, `from a.b import c` (as a.b and a.b.c, since
    c may be a module), relative forms resolved against tiltmap.devsim."""
    tree = ast.parse(path.read_text(), str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                pkg = ["tiltmap", "devsim"][:max(0, 3 - node.level)] if node.level <= 2 else []
                base = ".".join(pkg + ([base] if base else []))
            out.append(base)
            out += [f"{base}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", "")) in (
                "import_module", "__import__"):
            out += [a.value for a in node.args if isinstance(a, ast.Constant) and isinstance(a.value, str)]
    return out


def test_devsim_imports_nothing_of_the_models_it_judges():
    files = sorted(DEVSIM.rglob("*.py"))
    assert len(files) >= 10 and DEVSIM / "stepper.py" in files
    bad = []
    for f in files:
        for mod in imported_modules(f):
            if any(p.search(mod) for p in FORBIDDEN):
                bad.append(f"{f.relative_to(paths.REPO)}: {mod}")
        # the textual forms too, in case an import hides where ast.walk does not look
        for line in f.read_text().splitlines():
            s = line.strip()
            if re.match(r"(from|import)\s", s) and re.search(
                    r"ptu_driver(\.|\s+import\s+.*\b)profile\b|laser_driver(\.|\s+import\s+.*\b)timing\b"
                    r"|\bsync\b", s):
                bad.append(f"{f.relative_to(paths.REPO)}: {s}")
    assert not bad, ("devsim must not import the driver's motion model, the laser driver's timing or sync: " +
                     "; ".join(bad))


def test_devsim_does_not_load_them_indirectly_either():
    """Importing every devsim module (in a fresh interpreter: this file imports profile.py
    itself) loads only the two protocol codecs of the drivers."""
    import subprocess
    import sys
    mods = [f"tiltmap.devsim.{f.stem}" for f in sorted(DEVSIM.glob("*.py")) if f.stem != "__main__"]
    code = ("import sys\n" + "".join(f"import {m}\n" for m in mods) +
            "print(' '.join(sorted(m for m in sys.modules if 'driver' in m or 'sync' in m)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert set(out.stdout.split()) <= {"tiltmap.laser_driver", "tiltmap.laser_driver.scip",
                                       "tiltmap.ptu_driver", "tiltmap.ptu_driver.protocol"}, out.stdout


def test_the_grep_sees_both_import_forms(tmp_path):
    f = tmp_path / "x.py"
    f.write_text("import tiltmap.ptu_driver.profile\nfrom tiltmap.laser_driver import timing\n"
                 "from ..ptu_driver.profile import AxisMove\nimport importlib\n"
                 "importlib.import_module('tiltmap.sync')\n")
    mods = imported_modules(f)
    assert sum(any(p.search(m) for p in FORBIDDEN) for m in mods) >= 4


# ------------------------------------------------------------------ the physics on its own
def test_the_physics_obeys_its_own_rules_under_random_commands():
    """Random target, speed and halt commands mid-move: the position never jumps, the
    acceleration is never beyond a, a speed changes at once only at or below the base speed,
    and the axis ends at rest on its last target."""
    rng = np.random.default_rng(5)
    for trial in range(40):
        vb = float(rng.choice([0.0, 200.0, 1000.0]))
        a = float(rng.choice([2000.0, 8000.0]))
        ax = StepperAxis(0.0, 0.0, 2000.0, vb, a)
        t, target = 0.0, 0.0
        for _ in range(6):
            t += float(rng.uniform(0.01, 0.6))
            r = rng.uniform()
            if r < 0.6:
                target = float(rng.integers(-4000, 4000))
                ax.command(t, target=target, speed=float(rng.choice([300.0, 900.0, 2000.0, 4500.0])))
            elif r < 0.85:
                ax.command(t, speed=float(rng.choice([300.0, 1500.0, 3500.0])))
            else:
                target = ax.halt(t)
        end = ax.rest_time()
        # at rest on the last target (after a halt: where halt() said it would stop)
        assert end is not None and ax.target == pytest.approx(target, abs=1e-6)
        assert ax.position(end + 0.01) == pytest.approx(target, abs=1e-6)
        pieces = ax.pieces()
        T = np.array([p[0] for p in pieces])
        P = np.array([p[1] for p in pieces])
        U = np.array([p[2] for p in pieces])
        A = np.array([p[3] for p in pieces])
        assert np.all(np.abs(A) <= a * (1 + 1e-12))
        dur = np.diff(T)
        p_end = P[:-1] + U[:-1] * dur + 0.5 * A[:-1] * dur ** 2
        u_end = U[:-1] + A[:-1] * dur
        assert np.max(np.abs(p_end - P[1:])) < 1e-6, f"trial {trial}: the position jumped"
        jump = np.abs(u_end - U[1:]) > 1e-6
        assert np.all(np.maximum(np.abs(u_end), np.abs(U[1:]))[jump] <= vb + 1e-6), \
            f"trial {trial}: a speed changed at once above the base speed"
        moving = (U[:-1] != 0) | (A[:-1] != 0)
        assert np.all(dur[moving] <= ax.tick + 1e-12), "a piece of motion longer than a tick"


def test_speed_jumps_only_at_or_below_the_base_speed():
    """The controller starts at min(v, vb), steps from vb to a lower v, stops from vb; it never
    changes its speed at once above vb."""
    for v_new in (500.0, 1500.0, 3000.0):
        ax = StepperAxis(0.0, 0.0, 2000.0, 1000.0, 8000.0)
        ax.command(0.0, target=6000.0)
        ax.command(1.0, speed=v_new)
        ax.rest_time()
        pieces = ax.pieces()
        jumps = 0
        for (t0, p0, u0, a0), (t1, p1, u1, a1) in zip(pieces, pieces[1:]):
            u_end = u0 + a0 * (t1 - t0)
            if abs(u_end - u1) > 1e-6:
                jumps += 1
                assert max(abs(u_end), abs(u1)) <= 1000.0 + 1e-6, (v_new, t1, u_end, u1)
        assert jumps == (2 if v_new < 1000 else 1)       # (vb -> v,) the stop from vb or v


@pytest.mark.parametrize("init,end,v,vb,a", [
    (0, -3000, 2000, 1000, 8000),      # trapezoid
    (-3000, -2500, 3000, 200, 4000),   # triangle
    (-2500, -1500, 389, 1000, 4000),   # below the base speed: constant speed
    (0, 2411, 4666, 1000, 8000),       # 60 deg/s trapezoid
    (0, 40, 2000, 1000, 8000),         # a short triangle
    (0, 3000, 2000, 0, 8000)])         # no base speed
def test_moves_from_rest_are_design_section_4(init, end, v, vb, a):
    """From rest, the controller's trajectory is DESIGN §4 (written out in the test helpers),
    at any tick: the tick does not enter the result."""
    taus = np.linspace(-0.05, abs(end - init) / min(v, 1000) + 0.5, 20001)
    want = tilt_formula(taus, init, end, v, vb, a)
    for tick in (0.0001, 0.0005, 0.001):
        ax = StepperAxis(10.0, init, v, vb, a, tick_s=tick)
        ax.command(10.0, target=end)
        got = ax.positions(10.0 + taus)
        assert np.max(np.abs(got - want)) < 1e-6, tick


# ------------------------------------------------------------------ 4. the driver vs the physics
class SimTime:
    """One simulated clock for the driver (host time.time() / monotonic()) and the emulator."""

    def __init__(self):
        self.t = 100.0

    def now(self) -> float:
        return self.t

    def time(self) -> float:
        return self.t + 2.5e-7            # int(time() * 1e6) is the microsecond of t, not one less

    def monotonic(self) -> float:
        # the driver's reply deadline: advances on its own, so a missing reply ends in a timeout
        self.polls = getattr(self, "polls", 0) + 1
        return self.t + self.polls * 1e-3

    def sleep(self, s: float) -> None:
        self.t += s

    def host_utime(self, t: float) -> int:
        return int(round(t * 1e6))


class NoLink:
    master = None

    def write(self, data: bytes) -> None:
        pass


class LineToEmulator:
    """The driver's serial port: every write is executed by the emulator at the simulated
    instant; its replies come back on read()."""

    def __init__(self, emu: PtuEmulator):
        self.emu, self.rx = emu, bytearray()

    def write(self, data: bytes) -> int:
        self.emu.inbuf += data
        self.emu.process_input()
        while self.emu.out:
            self.rx += self.emu.out.pop(0)[1]
        return len(data)

    @property
    def in_waiting(self) -> int:
        return len(self.rx)

    def read(self, n: int = 1) -> bytes:
        out = bytes(self.rx[:n])
        del self.rx[:n]
        return out

    def reset_input_buffer(self) -> None:
        self.rx.clear()

    def close(self) -> None:
        pass


class Counters(dict):
    def count(self, name: str, n: int = 1) -> None:
        self[name] = self.get(name, 0) + n


class Log:
    def info(self, *a):
        pass

    def once(self, *a):
        pass


class Rig:
    """The real PtuDriver on the real PtuEmulator, on one simulated clock."""

    def __init__(self, monkeypatch, model: PtuModel | None = None):
        self.clock = SimTime()
        monkeypatch.setattr(driver_mod, "time", self.clock)
        # the whole trajectory kept: the comparison asks for the tilt over every move afterwards
        self.emu = PtuEmulator(NoLink(), self.clock, model or PtuModel(history_s=math.inf))
        self.motions: list[dict] = []
        self.drv = PtuDriver(PtuParams(port="sim"), Counters(), Log(), threading.Event(),
                             self.motions.append, lambda s: None, lambda *a: None)
        self.drv.port = LineToEmulator(self.emu)
        self.drv.initialise()
        self.drv.connected = True
        self.t_first = None

    def at(self, t: float, kind: int, tilt: float = 0.0, speed_steps: float = 0.0):
        """A ptu_command_t for the tilt, `t` s after the first command (whole microseconds)."""
        if self.t_first is None:
            self.t_first = self.clock.t + 0.5
        self.clock.t = self.t_first + round(t * 1e6) / 1e6
        value = tilt * RES if kind in (ptu_command_t.MOVE_ABSOLUTE, ptu_command_t.MOVE_RELATIVE) else \
            speed_steps * RES
        self.drv.execute(ptu_command(kind, ptu_command_t.AXIS_TILT, 0.0, value,
                                     tilt_speed=speed_steps * RES if kind != ptu_command_t.SET_SPEED else 0.0))

    def halt(self, t: float):
        self.clock.t = self.t_first + round(t * 1e6) / 1e6
        self.drv.execute(ptu_command(ptu_command_t.HALT, ptu_command_t.AXIS_TILT))

    def compare(self) -> tuple[float, float]:
        """(max |sync's tilt from PTU_MOTION − the emulator's true tilt| in deg, at when (s
        after the first command)) from the first command until both are at rest."""
        moves = [(m["t0_utime"] / 1e6,
                  AxisMove(m["t0_utime"] / 1e6, m["from_rad"], m["to_rad"], m["speed_rad_s"],
                           m["base_speed_rad_s"], m["accel_rad_s2"], u0=m["start_speed_rad_s"]))
                 for m in self.motions if m["axis"] == 2]
        assert moves, "the driver published no tilt motion"
        end = max(max(m.end_time for _, m in moves), self.emu.axes["T"].model.rest_time())
        times = np.arange(self.t_first, end + 0.2, 1e-4)
        t0s = np.array([t0 for t0, _ in moves])
        k = np.searchsorted(t0s, times, side="right") - 1
        sync = np.zeros_like(times)
        for j, (_, m) in enumerate(moves):
            sel = k == j
            if sel.any():
                sync[sel] = m.positions(times[sel])
        true = self.emu.axes["T"].positions(times) * RES
        err = np.degrees(np.abs(sync - true))
        i = int(np.argmax(err))
        return float(err[i]), float(times[i] - self.t_first)


ABS, SPEED = ptu_command_t.MOVE_ABSOLUTE, ptu_command_t.SET_SPEED

# (name, commands: (t s, kind, tilt steps, speed steps/s)), all on the tilt from rest at 0 with
# the factory base speed 1000 steps/s and acceleration 8000 steps/s^2.  Cruising at 2000 steps/s
# towards 2400 from 0, the axis is at 1937.5 at t = 1 s (ramp 0.125 s, 187.5 steps) and needs
# 187.5 steps to brake to the base speed.
AGREE = [
    ("trapezoid", [(0, ABS, -2000, 2000)]),
    ("triangle", [(0, ABS, 300, 3000)]),
    ("below base speed (5 deg/s)", [(0, ABS, -1500, 389)]),
    ("above base speed (60 deg/s)", [(0, ABS, -2333, 4666)]),
    ("retarget farther while cruising", [(0, ABS, 2400, 2000), (1.0, ABS, 2411, 0)]),
    ("retarget nearer, still reachable, while cruising", [(0, ABS, 2400, 2000), (1.0, ABS, 2200, 0)]),
    ("retarget exactly at the braking distance", [(0, ABS, 2400, 2000), (1.0, ABS, 2125, 0)]),
    ("retarget farther while braking", [(0, ABS, 2400, 2000), (1.16, ABS, 2411, 0)]),
    ("retarget farther while accelerating", [(0, ABS, 100, 3000), (0.02, ABS, 1500, 0)]),
    ("reversal while cruising (above base speed)", [(0, ABS, 2400, 2000), (1.0, ABS, -2000, 0)]),
    ("reversal while accelerating", [(0, ABS, 2400, 4000), (0.1, ABS, -500, 0)]),
    ("speed raised while cruising", [(0, ABS, 2400, 2000), (0.5, SPEED, 0, 3500)]),
    ("speed lowered while cruising, still above base", [(0, ABS, 2400, 3000), (0.3, SPEED, 0, 1500)]),
    ("speed raised from below base", [(0, ABS, 2400, 500), (1.0, SPEED, 0, 2500)]),
    ("reversal below base speed", [(0, ABS, 2400, 500), (1.0, ABS, -1000, 0)]),
    ("thesis sweep after the move to its start", [(0, ABS, -3500, 3111), (3.0, ABS, 1166, 389)]),
]

DISAGREE = [
    # cruising at 2000, told 500 (< base): the controller brakes at a to 1000 (0.125 s, 187.5
    # steps) and then runs at 500; profile.py (v <= vb: "constant speed v throughout") drops to
    # 500 at once, 125 steps behind it, until the physics arrives
    ("speed lowered below base while moving above it", [(0, ABS, 2400, 2000), (0.5, SPEED, 0, 500)],
     "profile.py drops a speed above the base speed at once to a commanded speed at or below it "
     "(v <= vb: constant v from t0); the controller cannot decelerate faster than a: it brakes to vb "
     "first. Measured 1.607 deg (125 steps)"),
    # 62.5 steps ahead at 2000 steps/s needs 187.5 to brake: profile.py decelerates 'all the way'
    # and stops dead at the target at ~1732 steps/s; the controller brakes at a to vb, passes the
    # target by 125 steps and comes back
    ("retarget ahead, nearer than the braking distance", [(0, ABS, 2400, 2000), (1.0, ABS, 2000, 0)],
     "profile.py stops dead at a target nearer than the braking distance (at ~1732 steps/s, no "
     "deceleration limit); the controller brakes at a, overshoots by 125 steps and returns. "
     "Measured 1.607 deg (125 steps)"),
    ("retarget to where it is, while cruising", [(0, ABS, 2400, 2000), (1.0, ABS, 1938, 0)],
     "profile.py: a target at the current position while moving is reached at once (D = 0: no "
     "segment, instant stop from 2000 steps/s); the controller brakes to vb over 187.5 steps and "
     "comes back. Measured 2.404 deg (187 steps)"),
    # going away at 2000, a new target behind at 500 steps/s: profile.py turns round at once at
    # 500; the controller brakes 187.5 steps further away first
    ("reversal at a speed below base while moving above it", [(0, ABS, 2400, 2000), (1.0, ABS, -1000, 500)],
     "profile.py reverses at once when the new speed is at or below the base speed (v <= vb ignores "
     "u0); the controller brakes at a from 2000 to vb away from the target first. "
     "Measured 3.214 deg (250 steps)"),
]


def run_case(monkeypatch, cmds):
    rig = Rig(monkeypatch)
    for t, kind, tilt, speed in cmds:
        rig.at(t, kind, tilt, speed)
    return rig.compare()


@pytest.mark.parametrize("name,cmds", AGREE, ids=[c[0] for c in AGREE])
def test_driver_model_matches_the_physics(monkeypatch, name, cmds):
    err, when = run_case(monkeypatch, cmds)
    print(f"{name}: max {err:.3e} deg ({err / RES_DEG:.2e} steps) at +{when:.4f} s")
    assert err < TOL_DEG


@pytest.mark.parametrize("name,cmds,reason", DISAGREE, ids=[c[0] for c in DISAGREE])
def test_driver_model_disagrees_with_the_physics(monkeypatch, request, name, cmds, reason):
    request.node.add_marker(pytest.mark.xfail(strict=True, reason=reason))
    err, when = run_case(monkeypatch, cmds)
    print(f"{name}: max {err:.4f} deg ({err / RES_DEG:.1f} steps) at +{when:.4f} s")
    assert err < TOL_DEG


def test_halt_mid_move(monkeypatch):
    """A halt brakes at a to vb and stops; the driver describes it as a move to its stop point
    rounded to a whole step: half a step more."""
    rig = Rig(monkeypatch)
    rig.at(0, ABS, 2400, 2000)
    rig.halt(0.7003)
    err, when = rig.compare()
    print(f"halt: max {err:.3e} deg ({err / RES_DEG:.3f} steps) at +{when:.4f} s")
    assert err < HALT_TOL_DEG
    assert rig.emu.axes["T"].model.acceleration(rig.t_first + 0.72) == pytest.approx(-ACC)


# ------------------------------------------------------------------ latency (off by default)
def test_command_latency_and_jitter_delay_the_controller_not_the_reply(monkeypatch):
    rig = Rig(monkeypatch, PtuModel(command_latency_s=0.05, command_jitter_s=0.01, history_s=math.inf))
    rig.at(0, ABS, -2000, 2000)
    m = rig.motions[-1]
    axis = rig.emu.axes["T"]
    t_reply = m["t0_utime"] / 1e6
    start = axis.last_command_t - t_reply
    assert 0.05 <= start <= 0.06
    assert axis.model.position(t_reply + 0.0499) == 0.0 and axis.model.position(t_reply + 0.07) < 0
    err, _ = rig.compare()
    assert err > 0.1                          # the driver's t0 is 50..60 ms early: visible
    default = Rig(monkeypatch)
    default.at(0, ABS, -2000, 2000)
    assert default.emu.axes["T"].last_command_t == default.motions[-1]["t0_utime"] / 1e6

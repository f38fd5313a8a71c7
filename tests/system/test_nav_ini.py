"""services/nav's robot and method from MRPT's own .ini: the shipped diff-drive .ini drives MRPT's
differential-drive simulator through the office without any pose coming within the robot's
radius of an obstacle box or the pit; in robot mode (no simulator) the commands follow an
odometry published on ROBOT_POSE, drop to zero within nav.odometry_timeout when it stops and come
back when it returns; a missing, malformed or refused .ini stops the program with the file's name."""
from __future__ import annotations

import math
import subprocess
import threading
import time

import pytest

from tiltmap import paths
from tiltmap.evaluation import truth_grid as tg
from tiltmap.scene import Scene
from tiltmap.snapshot import encode_snapshot
from tiltmap_lcm import heartbeat_t, mls_snapshot_t, nav_grid_t, nav_path_t, pose2d_t

GEOM = tg.GridGeometry(-1.0, -1.0, 0.05, 200, 160)
ROBOT, FAR_SIDE = (2.0, 3.0), (6.3, 4.7)   # across the office, past the table
ROBOT_SIZE, STEP = 0.5, 0.1                # projection2d.toml's robot height and step (m)
DIFFDRIVE = paths.REPO / "services/nav/diffdrive.ini"
ODOMETRY_TIMEOUT = 0.5


@pytest.fixture(scope="module")
def office():
    scene = Scene.load(paths.SCENES / "office.json")
    _, obs, body = tg.sweep_map(scene, GEOM, pans_deg=(0.0, 90.0, 180.0, 270.0))
    return scene, body


def pose(x, y, theta=0.0, vx=0.0, vy=0.0, omega=0.0):
    p = pose2d_t()
    p.utime, p.x, p.y, p.theta, p.vx, p.vy, p.omega = int(time.time() * 1e6), x, y, theta, vx, vy, omega
    return p


def counter(m, name):
    return dict(zip(m.counter_names, m.counter_values)).get(name, 0)


def start(bus, body, *sets):
    """projection2d and nav (with `sets`) on the bus, the robot's pose and the office's snapshot
    sent: (listener, nav's process)."""
    listener = bus.listen({"NAV_GRID": nav_grid_t, "NAV_PATH": nav_path_t, "NAV_SIM_POSE": pose2d_t,
                           "NAV_CMD_VEL": pose2d_t, "HEARTBEAT": heartbeat_t})
    bus.spawn([paths.binary("tiltmap-projection2d"), "--config",
               paths.REPO / "services/projection2d/projection2d.toml"], "projection2d")
    args = [paths.binary("tiltmap-nav"), "--config", paths.REPO / "services/nav/nav.toml"]
    for s in sets:
        args += ["--set", s]
    nav = bus.spawn(args, "nav")
    for name in ("projection2d", "nav"):
        try:
            listener.wait_for("HEARTBEAT", lambda m, n=name: m.name == n, timeout=15)
        except TimeoutError:
            raise AssertionError(f"{name} did not start: {bus.log_of(nav)[-2000:]}")
    bus.publish("ROBOT_POSE", pose(*ROBOT))
    listener.wait_for("HEARTBEAT", lambda m: m.name == "projection2d" and counter(m, "poses_in") >= 1, timeout=5)
    env = mls_snapshot_t()
    env.utime, env.seq, env.request_id, env.sweep_id, env.points_inserted = 5_000_000, 1, 0, 0, 0
    bus.publish("MLS_SNAPSHOT", encode_snapshot(body, env))
    listener.wait_for("NAV_GRID", timeout=10)
    listener.wait_for("HEARTBEAT", lambda m: m.name == "nav" and counter(m, "grids_in") >= 1, timeout=5)
    return listener, nav


def footprints(scene):
    """(name, x0, x1, y0, y1) of what the robot must keep its radius from: every box reaching into
    its band (step .. robot height above the floor) and the pit's opening."""
    out = []
    for b in scene.boxes:
        lo, hi = b.center[2] - b.half[2], b.center[2] + b.half[2]
        if b.name == "pit_bottom" or (hi > STEP and lo < ROBOT_SIZE):
            out.append((b.name, b.center[0] - b.half[0], b.center[0] + b.half[0],
                        b.center[1] - b.half[1], b.center[1] + b.half[1]))
    return out


def clearance(boxes, x, y):
    """The distance from (x, y) to the nearest footprint, and its name."""
    best = (math.inf, "")
    for name, x0, x1, y0, y1 in boxes:
        d = math.hypot(max(x0 - x, 0.0, x - x1), max(y0 - y, 0.0, y - y1))
        best = min(best, (d, name))
    return best


def test_diffdrive_ini_drives_the_simulated_robot_through_the_office(bus, office):
    scene, body = office
    t0 = time.monotonic()
    listener, nav = start(bus, body, f"nav.reactive_ini={DIFFDRIVE}", "nav.realtime_factor=0")
    bus.publish("ROBOT_POSE", pose(*ROBOT))
    listener.wait_for("HEARTBEAT", lambda m: m.name == "nav" and counter(m, "poses_in") >= 2, timeout=5)
    bus.publish("NAV_GOAL", pose(*FAR_SIDE))
    path = listener.wait_for("NAV_PATH", timeout=10)
    assert path.found, bus.log_of(nav)[-2000:]
    radius = path.robot_radius_m
    assert radius == pytest.approx(0.20)  # the .ini's RobotModel_circular_shape_radius, not the toml's
    # The drive runs in simulated time as fast as the CPU allows: 3-10 s alone, but the diff-drive
    # PTGs are costly and under make test's full load one drive was still 0.5 m short after 60 s.
    try:
        listener.wait_for("NAV_SIM_POSE", lambda m: math.hypot(m.x - FAR_SIDE[0], m.y - FAR_SIDE[1]) < 0.2
                          and abs(m.vx) < 0.02 and abs(m.omega) < 0.02, timeout=200)
    except TimeoutError:
        last = listener.messages["NAV_SIM_POSE"][-1:]
        raise AssertionError(f"not at the goal; last {[(p.x, p.y) for p in last]}: {bus.log_of(nav)[-2000:]}")
    poses = list(listener.messages["NAV_SIM_POSE"])
    log = bus.log_of(nav)
    assert "differential drive" in log and "diffdrive.ini" in log
    # A differential drive never moves sideways (the simulator's world velocity is of the heading
    # at the step's start, the pose's heading of its end: a rounding's worth of vy).
    assert max(abs(p.vy) for p in poses) < 1e-3
    assert max(abs(p.vx) for p in poses) > 0.2
    # Every simulated pose keeps the robot's radius from every obstacle box and the pit.
    boxes = footprints(scene)
    worst = min(clearance(boxes, p.x, p.y) + ((p.x, p.y),) for p in poses)
    travelled = sum(math.dist((a.x, a.y), (b.x, b.y)) for a, b in zip(poses, poses[1:]))
    print(f"\ndiff-drive: {len(poses)} poses, {travelled:.2f} m driven (path {path.length_m:.2f} m), "
          f"smallest clearance {worst[0]:.3f} m to {worst[1]} at {worst[2][0]:.2f},{worst[2][1]:.2f} "
          f"(radius {radius:.2f} m), {time.monotonic() - t0:.1f} s")
    assert worst[0] >= radius, f"the robot touched {worst[1]} at {worst[2]}: clearance {worst[0]:.3f} m"
    beat = listener.wait_for("HEARTBEAT", lambda m: m.name == "nav" and counter(m, "goals_reached") >= 1,
                             timeout=5)
    assert counter(beat, "goals_failed") == 0
    assert nav.poll() is None


class FakeRobot:
    """A differential-drive robot's odometry at 20 Hz on ROBOT_POSE: it integrates the last
    NAV_CMD_VEL (vx, omega) until stopped."""

    def __init__(self, bus, listener, xy):
        self.bus, self.listener = bus, listener
        self.x, self.y, self.theta = xy[0], xy[1], 0.0
        self.running = threading.Event()
        self.quit = threading.Event()
        self.last_sent = 0.0
        self.thread = threading.Thread(target=self._loop, daemon=True)
        self.running.set()
        self.thread.start()

    def _loop(self):
        dt = 0.05
        while not self.quit.is_set():
            if self.running.is_set():
                cmds = self.listener.messages["NAV_CMD_VEL"]
                v, w = (cmds[-1].vx, cmds[-1].omega) if cmds else (0.0, 0.0)
                self.theta += w * dt
                self.x += v * math.cos(self.theta) * dt
                self.y += v * math.sin(self.theta) * dt
                self.bus.publish("ROBOT_POSE", pose(self.x, self.y, self.theta, v, 0.0, w))
                self.last_sent = time.monotonic()
            time.sleep(dt)

    def close(self):
        self.quit.set()
        self.thread.join(timeout=2)


def moving(c):
    return math.hypot(c.vx, c.vy) > 0.02 or abs(c.omega) > 0.02


@pytest.mark.timing   # the zero command within the timeout + 0.25 s: a latency, run alone
def test_robot_mode_stops_when_the_odometry_goes_quiet(bus, office):
    scene, body = office
    listener, nav = start(bus, body, f"nav.reactive_ini={DIFFDRIVE}", "nav.mode=robot",
                          f"nav.odometry_timeout={ODOMETRY_TIMEOUT}")
    robot = FakeRobot(bus, listener, ROBOT)
    try:
        listener.wait_for("HEARTBEAT", lambda m: m.name == "nav" and counter(m, "poses_in") >= 5, timeout=5)
        bus.publish("NAV_GOAL", pose(*FAR_SIDE))
        assert listener.wait_for("NAV_PATH", timeout=10).found
        cmds = listener.messages["NAV_CMD_VEL"]
        listener.wait_for("NAV_CMD_VEL", moving, timeout=10, count=5)
        assert not listener.messages["NAV_SIM_POSE"], "robot mode runs no simulator"
        time.sleep(1.0)  # it drives a while
        assert math.dist((robot.x, robot.y), ROBOT) > 0.1

        robot.running.clear()  # the odometry goes quiet
        time.sleep(0.06)
        quiet_since, n = robot.last_sent, len(cmds)
        stopped_at = None
        deadline = time.monotonic() + ODOMETRY_TIMEOUT + 2.0
        while time.monotonic() < deadline and stopped_at is None:
            for c in cmds[n:]:
                if not moving(c) and (c.vx, c.vy, c.omega) == (0.0, 0.0, 0.0):
                    stopped_at = time.monotonic()
                    break
            time.sleep(0.005)
        assert stopped_at is not None, f"no zero command after the odometry stopped: {bus.log_of(nav)[-1500:]}"
        delay = stopped_at - quiet_since
        print(f"\nzero command {delay:.3f} s after the last odometry (timeout {ODOMETRY_TIMEOUT} s)")
        assert delay <= ODOMETRY_TIMEOUT + 0.25
        # ... and zeros it stays while the odometry is quiet.
        m = len(cmds)
        time.sleep(0.5)
        held = cmds[m:]
        assert len(held) >= 5 and not any(moving(c) for c in held)
        beat = listener.wait_for("HEARTBEAT", lambda b: b.name == "nav" and counter(b, "odometry_timeouts") >= 1,
                                 timeout=5)
        assert "no odometry" in beat.detail
        assert "navigation paused" in bus.log_of(nav)

        robot.running.set()  # the odometry comes back: the navigation resumes
        since = cmds[-1].utime
        listener.wait_for("NAV_CMD_VEL", lambda c: c.utime > since and moving(c), timeout=5)
        assert "navigation resumed" in bus.log_of(nav)
    finally:
        robot.close()
    assert nav.poll() is None


def run_nav(*sets, timeout=20):
    args = [str(paths.binary("tiltmap-nav")), "--config", str(paths.REPO / "services/nav/nav.toml")]
    for s in sets:
        args += ["--set", s]
    return subprocess.run(args, capture_output=True, text=True, timeout=timeout)


def test_a_missing_or_bad_ini_fails_with_its_name(tmp_path):
    out = run_nav(f"nav.reactive_ini={tmp_path / 'no_such_robot.ini'}")
    assert out.returncode != 0
    assert "no_such_robot.ini" in out.stderr, out.stderr

    garbage = tmp_path / "garbage.ini"
    garbage.write_text("[CReactiveNavigationSystem]\nPTG_COUNT = 1\nthis is not an ini line\n")
    out = run_nav(f"nav.reactive_ini={garbage}")
    assert out.returncode != 0
    assert "garbage.ini:3" in out.stderr, out.stderr

    unknown = tmp_path / "unknown_ptg.ini"
    unknown.write_text(DIFFDRIVE.read_text().replace("CPTG_DiffDrive_C", "CPTG_NoSuchFamily"))
    out = run_nav(f"nav.reactive_ini={unknown}")
    assert out.returncode != 0
    assert "unknown_ptg.ini" in out.stderr and "CPTG_NoSuchFamily" in out.stderr, out.stderr

    refused = tmp_path / "refused.ini"  # MRPT itself refuses it: a required key left out
    refused.write_text(DIFFDRIVE.read_text().replace("holonomic_method = CHolonomicFullEval", ""))
    out = run_nav(f"nav.reactive_ini={refused}")
    assert out.returncode != 0
    assert "refused.ini" in out.stderr and "holonomic_method" in out.stderr, out.stderr
    print("\n" + out.stderr.strip())

    out = run_nav("nav.mode=boat")
    assert out.returncode != 0 and "nav.mode" in out.stderr

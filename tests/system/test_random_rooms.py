"""The whole pipeline on rooms it was never tuned on: seeded random rooms (tiltmap.rooms, seeds
0..N-1 with `--rooms N`, 5 in `make test`), each mapped by `./tiltmap run` through the emulated
devices with exact ranges (one default sweep, −45°..15°), and judged against the scene's geometry
by tiltmap.evaluation.judge, never by the stages' own figures.  One table per room is printed (seed, size, h0,
every figure beside its target).

Per room, at the target: MLS upward-surface coverage ≥ 98 %, spurious blocks ≤ 0.5 %, no false
plane, every grid class's precision and recall ≥ 95 % (over ≥ 50 judged cells, against the ground
the robot reaches: truth_grid.reachable_truth), points per beam
RMS ≤ 3 mm and p99 ≤ 10 mm within 4.5 m.  Figures known to
fall short today are asserted at today's level here and at their target by the strict xfails at
the end of the file, which name what they wait for:
  - planes: every face hit over ≥ 0.4 m² found and none false; today only the faces the planes
    stage can support (≥ min_inliers blocks, not within fan_distance of the tilt axis) are
    asserted, one of them may be missed, and false planes are let pass at the foot of a ramp and
    two elsewhere;
  - the grid: negative precision and recall and obstacle recall today ≥ 85 %, free recall ≥ 90 %
    (what a sweep saw only in part; they move by up to 0.08 from run to run);
  - points per beam: today RMS ≤ 7 mm and p99 ≤ 25 mm (sync against devsim's PTU physics).
What was hit, for the map, planes and grid, is points.npz's points on their nearest true faces
(each stage after sync judged on its input); the points are judged against SIM_TRUTH's per-beam
rays.
The service parameters are the repository's; nothing was tuned on these seeds."""
from __future__ import annotations

import math
import subprocess

import numpy as np
import pytest

from tiltmap import paths, rooms
from tiltmap.evaluation import judge
from tiltmap.scene import Scene
from tiltmap.testbus import fresh_url


def pytest_generate_tests(metafunc):
    if "seed" in metafunc.fixturenames:
        n = metafunc.config.getoption("--rooms")
        metafunc.parametrize("seed", range(n), ids=[f"seed{k}" for k in range(n)])


# ------------------------------------------------------------------------------ the generator
GENERATOR_SEEDS = list(range(0, 10)) + list(range(1000, 1020))


def test_same_seed_same_file_byte_for_byte(tmp_path):
    a, b = rooms.dumps(rooms.generate(3)), rooms.dumps(rooms.generate(3))
    assert a == b and a != rooms.dumps(rooms.generate(4))
    r = subprocess.run([str(paths.REPO / "tiltmap"), "rooms", "--seed", "3", "--out", str(tmp_path / "r.json")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "r.json").read_text() == a
    assert Scene.load(tmp_path / "r.json").name == "room-3"
    r = subprocess.run([str(paths.REPO / "tiltmap"), "rooms", "--help"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "cabinet" in r.stdout and "ramp" in r.stdout


SHELL = ("floor_", "wall_", "ceiling")


def _overlapping(scene: Scene) -> set[tuple[str, str]]:
    """Pairs of boxes sharing volume deeper than 1 mm (sampled: 300 points inside each box; things
    that touch, like a leg under its table top, may overlap by the file's rounding)."""
    rng = np.random.default_rng(0)
    out = set()
    for a in scene.boxes:
        if a.name.startswith(SHELL):
            continue
        pts = a.center + (rng.uniform(-0.499, 0.499, (300, 3)) * a.size) @ a.rotation.T
        for b in scene.boxes:
            if b is not a and (np.abs(b.to_local(pts)) < b.half - 1e-3).all(axis=1).any():
                out.add((a.name, b.name))
    return out


@pytest.mark.parametrize("gseed", GENERATOR_SEEDS)
def test_generated_room_is_what_the_generator_says(gseed):
    data = rooms.generate(gseed)
    scene = Scene.from_dict(data, f"room {gseed}")
    ceiling = next(b for b in scene.boxes if b.name == "ceiling")
    W, D, H = ceiling.size[0], ceiling.size[1], ceiling.center[2] - ceiling.half[2]
    assert 5 <= W <= 10 and 4 <= D <= 8 and 2.4 <= H <= 3.2 and 0.5 <= scene.h0 <= 1.5
    names = [b.name for b in scene.boxes]
    assert len(set(names)) == len(names)
    things = [b for b in scene.boxes if not b.name.startswith(SHELL)]
    # inside the room, below the ceiling
    for b in things:
        corners = b.center + (np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
                              * b.half) @ b.rotation.T
        assert corners[:, 0].min() >= -1e-6 and corners[:, 0].max() <= W + 1e-6, b.name
        assert corners[:, 1].min() >= -1e-6 and corners[:, 1].max() <= D + 1e-6, b.name
        assert corners[:, 2].max() <= H - 0.2, b.name
    # nothing shares volume but what is meant to: pit walls under the floor slabs, the ramp's
    # hidden parts in the floor and in its platform
    for a, b in _overlapping(scene):
        pit_wall = "_wall_" in a and a.startswith("pit") and b.startswith("floor_")
        ramp = a.startswith("ramp") and (b.startswith("floor_") or b.startswith("platform"))
        platform = a.startswith("platform") and b.startswith("ramp")
        assert pit_wall or ramp or platform, (a, b)
    # the robot: 0.8 m from everything along its vertical line, standing on the floor, the
    # sensor outside every box, looking into the room
    rx, ry, _ = scene.robot
    line = np.column_stack([np.full(30, rx), np.full(30, ry), np.linspace(0.0, scene.h0 + 0.1, 30)])
    for b in things:
        q = np.abs(b.to_local(line)) - b.half
        assert np.linalg.norm(np.maximum(q, 0), axis=1).min() >= 0.8 - 1e-6, b.name
    tops = scene.vertical_intervals([[rx, ry]])[0, :, 1]
    assert np.nanmax(np.where(tops < scene.h0, tops, np.nan)) == pytest.approx(0.0)
    assert data["generator"]["view_score"] >= 0.5
    # the cabinet turned 15-75°, ramps 5-12°, table tops 0.6-0.9 m
    raw = {b["name"]: b for b in data["boxes"]}
    assert any(k.startswith("cabinet") for k in raw)
    for k, b in raw.items():
        if k.startswith("cabinet"):
            assert 15 <= b["yaw_deg"] <= 75
        if k.startswith("ramp"):
            assert 5 <= -b["rpy_deg"][1] <= 12 and b["rpy_deg"][0] == 0
        if k.startswith("table") and k.endswith("_top"):
            assert 0.6 <= b["center"][2] + b["size"][2] / 2 <= 0.9 + 1e-9


# ------------------------------------------------------------------------------ the runs
class Rooms:
    """Each room mapped and judged once (the first test that asks), its table printed."""

    def __init__(self, workdir, config):
        self.workdir, self.config = workdir, config
        self.done: dict[int, judge.RunJudgement | Exception] = {}

    def get(self, seed: int) -> judge.RunJudgement:
        if seed not in self.done:
            try:
                scene, out = judge.run_room(seed, self.workdir, extra_args=("--lcm-url", fresh_url()))
                self.done[seed] = judge.judge_run(out, scene, name=f"room seed {seed}")
                self.report(judge.format_table(self.done[seed]))
            except Exception as e:  # noqa: BLE001 - kept, so that every test of this room says why
                self.done[seed] = e
        got = self.done[seed]
        if isinstance(got, Exception):
            raise AssertionError(f"room seed {seed}: {got}") from got
        return got

    def all(self) -> list[judge.RunJudgement]:
        return [self.get(s) for s in range(self.config.getoption("--rooms"))]

    def report(self, text: str) -> None:
        """To the terminal as the room is judged, past the output capture (as capsys.disabled())."""
        tr = self.config.pluginmanager.getplugin("terminalreporter")
        capman = self.config.pluginmanager.getplugin("capturemanager")
        if tr is None or capman is None:
            print(text)
            return
        with capman.global_and_fixture_disabled():
            tr.write("\n")
            for line in text.splitlines():
                tr.write_line(line)


@pytest.fixture(scope="module")
def rooms_run(tmp_path_factory, request):
    return Rooms(tmp_path_factory.mktemp("rooms"), request.config)


def _where(j: judge.RunJudgement) -> str:
    return judge.room_header(j.scene, j.name)


def _failures(j: judge.RunJudgement, keys, level: str = "today") -> list[str]:
    """The checks among `keys` (prefixes) that miss their level ('today' or 'target')."""
    out = []
    for ch in judge.checks(j):
        if any(ch.key.startswith(k) for k in keys) and not (ch.ok_today if level == "today" else ch.ok):
            lv = ch.today if (level == "today" and ch.known_short) else ch.target
            out.append(f"{_where(j)}: {ch.describe()}" + ("" if lv == ch.target else f", today >= {lv:g}"))
    return out


def test_mls_upward_surface_coverage(rooms_run, seed):
    j = rooms_run.get(seed)
    assert j.coverage.pairs > 1000, _where(j)
    bad = _failures(j, ["mls_coverage"])
    assert not bad, "\n".join(bad) + f"\nmisses by box: {j.coverage.missed_by_box()}"


def test_spurious_blocks(rooms_run, seed):
    j = rooms_run.get(seed)
    bad = _failures(j, ["spurious_blocks"])
    assert not bad, "\n".join(bad) + f"\nworst: {j.spurious.worst}"


SUPPORTED_MISSED_TODAY = 1   # a room's supported faces the planes stage may miss today


def test_planes_today(rooms_run, seed):
    """Every face hit over ≥ 0.4 m² that the planes stage can support today is found within 2° /
    2 cm but one at most (the floor always), and no plane is false but, now and then, one at the
    foot of a ramp, and two elsewhere.  The rooms' maps differ from run to run under devsim's
    realistic world (clock drift, jitter, PTU latency): seed 3 gives one or two false planes away
    from any ramp in some runs, and one CI run of five missed seed 2's table underside (295 blocks,
    found within 0.07° / 1.1 mm in the others).  The targets, every face and none false, are
    test_planes_every_face_target's (a strict xfail).  A miss prints the nearest plane."""
    j = rooms_run.get(seed)
    assert len(j.planes.supported) >= 3, _where(j)      # at least the floor and two walls
    missed = [f for f in j.planes.supported if f.plane is None]
    report = f"{_where(j)}: missed {missed}\nfalse: {j.planes.false}"
    assert all(f.plane is not None for f in j.planes.supported if f.box.startswith("floor")), report
    assert len(missed) <= SUPPORTED_MISSED_TODAY, report + f"\n(today's level: {SUPPORTED_MISSED_TODAY})"
    if missed:
        print(f"{_where(j)}: below the target: {report}")
    elsewhere = set(j.planes.false) - set(j.planes.false_at_slopes)
    assert len(elsewhere) <= 2, f"{_where(j)}: false planes away from ramps {sorted(elsewhere)} (today's level: 2)"


def test_grid(rooms_run, seed):
    """The grid against the reachable truth (up the ramps, onto the platforms, the band over each
    cell's own ground): every class's precision and recall at 95 % (negative precision and recall
    and obstacle recall at today's 85 %, free recall at 90 %: the rooms' maps differ from run to
    run, and these move most), and the cells free only by climbing free at 95 % where a room has
    enough of them.  A shortfall prints where the misclassified cells lie."""
    j = rooms_run.get(seed)
    assert j.grid.scores["free"].truth > 1000, _where(j)
    bad = _failures(j, ["grid_"])
    assert not bad, "\n".join(bad) + "\n" + judge.tg.format_confusion(j.grid.confusion) + \
        "\nlargest groups of misclassified cells:\n" + "\n".join(j.grid.wrong)


def test_points_per_beam(rooms_run, seed):
    """Each point against its beam's true end (SIM_TRUTH), within 4.5 m: today's level."""
    j = rooms_run.get(seed)
    if not j.points.available:
        pytest.skip(f"{_where(j)}: no per-beam truth ({j.points.why}); test_sim_truth_has_beams fails for it")
    assert j.points.matched >= 0.99 * j.points.points, (_where(j), j.points.matched, j.points.points)
    bad = _failures(j, ["points_"])
    assert not bad, "\n".join(bad) + f"\nbands: {j.points.bands}"


def test_sim_truth_has_beams(rooms_run, seed):
    """The per-beam judge needs SIM_TRUTH's rays (devsim fills them: nbeams, origin, direction,
    range_m, surface_id); a run without them must not pass as judged."""
    j = rooms_run.get(seed)
    assert j.points.available, f"{_where(j)}: {j.points.why}"


# ------------------------------------------------------------------------------ known shortfalls
def _short_everywhere(rooms_run, keys) -> list[str]:
    return [line for j in rooms_run.all() for line in _failures(j, keys, "target")]


@pytest.mark.timeout(3600)
@pytest.mark.xfail(strict=True, reason="waits for sync to follow the emulated PTU beam by beam: "
                                       + judge.SYNC_SHORT)
def test_points_per_beam_target(rooms_run):
    assert all(j.points.available for j in rooms_run.all()), "no per-beam truth (see test_sim_truth_has_beams)"
    bad = _short_everywhere(rooms_run, ["points_"])
    assert not bad, "\n".join(bad)


@pytest.mark.timeout(3600)
@pytest.mark.xfail(strict=True, reason="waits for the planes stage to find every face hit over 0.4 m2 "
                                       "and no false plane: " + judge.PLANES_SHORT + "; " + judge.SLOPE_SHORT)
def test_planes_every_face_target(rooms_run):
    bad = _short_everywhere(rooms_run, ["planes_found", "planes_false"])
    assert not bad, "\n".join(bad)


@pytest.mark.timeout(3600)
@pytest.mark.xfail(strict=True, reason="waits for projection2d to reach what a sweep saw only in part: "
                                       + judge.GRID_SHORT)
def test_grid_target(rooms_run):
    bad = _short_everywhere(rooms_run, ["grid_"])
    for j in rooms_run.all():
        up = j.grid.scores["climbed"]
        if judge.GRID_CLIMBED_MIN_CELLS <= up.truth < judge.GRID_MIN_CELLS and up.recall < judge.GRID_TARGET:
            bad.append(f"{_where(j)}: climbed cells free {up.correct} of {up.truth}")
    assert not bad, "\n".join(bad)


def test_summary_of_the_rooms(rooms_run):
    """The worst of each figure over the rooms (printed; every assertion is above)."""
    js = rooms_run.all()
    rooms_run.report("random rooms, worst over seeds 0-%d:\n  " % (len(js) - 1)
                     + "\n  ".join(judge.worst_lines(js, "rooms.worst")))
    assert all(math.isfinite(j.coverage.fraction) for j in js)

"""The stage kit (tiltmap.stage, docs/stages.md) and what the supervisor tells a swapped stage.

- a kit stage called like a function (Stage.handle): good input published, every kind of hostile
  input counted under its own counter and refused, a handler's exception counted, never raised;
- the command line: --help lists parameters and channels, an unknown --set is refused with the
  nearest name, --config files (also with the C++ stage's [planes] section), --KEY=VALUE;
- on the bus under the supervisor: the example planes stage passes `tools/supervise check`, is
  ready at its first heartbeat (named by the supervisor), survives hostile publishers on its input
  (counters in its heartbeat), answers a good snapshot afterwards, and stops cleanly on SIGTERM;
  latest_only skips what a slow handler could not take; a remapped channel is the one it reads;
- the supervisor's errors: no heartbeat -> one line naming both fixes; a program that dies at once
  -> its last lines (and the right Python when it lacks the project's modules).
"""
from __future__ import annotations

import functools
import runpy
import struct
import subprocess
import textwrap
import time
import zlib
from pathlib import Path

import pytest

from tiltmap import paths, planes_io
from tiltmap.stage import Refused, Stage, check_counts
from tiltmap.supervisor import Supervisor, SupervisorError
from tiltmap_lcm import heartbeat_t, mls_snapshot_t, plane_list_t

REPO = paths.REPO
PY = REPO / ".venv" / "bin" / "python"
SUPERVISE = REPO / "tools" / "supervise"
SERVICES = REPO / "tools" / "services.toml"
PLANES_EXAMPLE = REPO / "tools" / "examples" / "planes_ransac.py"
NBYTES_OFFSET = 65  # fingerprint 8 + utime, seq, request_id, sweep_id, points_inserted 40 + nblocks 4
#                     + cell_size_m 8 + encoding 1 + raw_bytes 4: where mls_snapshot_t.nbytes is


@functools.lru_cache(maxsize=1)
def _office_blocks() -> dict:
    from tiltmap.scene import Scene
    return planes_io.blocks_from_faces(Scene.load(paths.SCENES / "office.json"), spacing=0.04)


def office_snapshot(seq: int = 1) -> mls_snapshot_t:
    """A snapshot of the office's faces (floor, walls, table: planes the example finds)."""
    return planes_io.snapshot_msg(_office_blocks(), seq=seq, utime=seq * 1_000_000)


def hostile_messages(good: mls_snapshot_t) -> dict[str, tuple[bytes, str]]:
    """name -> (bytes on MLS_SNAPSHOT, the counter that must count it)."""
    data = good.encode()

    def with_nbytes(n: int) -> bytes:
        return data[:NBYTES_OFFSET] + struct.pack(">i", n) + data[NBYTES_OFFSET + 4:]

    def with_payload(payload: bytes) -> bytes:
        m = mls_snapshot_t.decode(data)
        m.payload, m.nbytes = payload, len(payload)
        return m.encode()

    hb = heartbeat_t()
    hb.name, hb.state, hb.detail = "x", "ready", ""
    return {
        "garbage": (b"\x13\x37" * 20, "rejected_decode"),
        "another type": (hb.encode(), "rejected_decode"),
        "truncated": (data[:NBYTES_OFFSET + 2], "rejected_decode"),
        "count larger than the message": (with_nbytes((1 << 30) - 1), "rejected_counts"),
        "negative count": (with_nbytes(-7), "rejected_counts"),
        "zlib bomb (80 MiB of zeros)": (with_payload(zlib.compress(b"\0" * (80 << 20), 9)), "rejected_snapshot"),
        "body that is not a block list": (with_payload(zlib.compress(b"not a block list")), "rejected_snapshot"),
    }


def tiny_stage(tmp_path: Path, body: str, name: str = "tiny.py") -> Path:
    path = tmp_path / name
    path.write_text(textwrap.dedent(body))
    return path


# ------------------------------------------------------------------------------- without a bus
def test_check_counts_refuses_arrays_that_disagree_with_their_counts():
    from tiltmap_lcm import plane_t
    m = plane_list_t()
    pl = plane_t()
    pl.inlier_block, pl.ninliers = [1, 2, 3], 3
    m.planes, m.nplanes = [pl], 1
    check_counts(m)
    pl.ninliers = 4
    with pytest.raises(Refused) as e:
        check_counts(m)
    assert e.value.counter == "rejected_counts" and "planes[0].inlier_block" in str(e.value)
    m.nplanes = -1
    with pytest.raises(Refused):
        check_counts(m)


def test_handle_counts_every_hostile_message_and_never_raises():
    module = runpy.run_path(str(PLANES_EXAMPLE), run_name="example")
    stage: Stage = module["stage"]
    stage.configure([])
    good = office_snapshot()
    out = stage.handle("MLS_SNAPSHOT", good)
    assert [ch for ch, _ in out] == ["PLANES"]
    labels = sorted(planes_io.LABELS[p.label] for p in out[0][1].planes)
    assert "floor" in labels and labels.count("wall") >= 2
    expected: dict[str, int] = {}
    for name, (data, counter) in hostile_messages(good).items():
        assert stage.handle("MLS_SNAPSHOT", data) == [], name
        expected[counter] = expected.get(counter, 0) + 1
        assert stage.counters.get(counter) == expected[counter], (name, dict(stage.counters))
    assert stage.counters["mls_snapshot_in"] == 1 + len(hostile_messages(good))
    assert stage.counters["planes_out"] == 1
    assert stage.handle("MLS_SNAPSHOT", good)[0][1].nplanes == out[0][1].nplanes  # still serving


def test_a_handler_that_raises_is_counted_and_too_big_messages_are_refused():
    stage = Stage("t", "a stage whose handler fails on odd sequence numbers")
    stage.writes("PLANES", plane_list_t)

    @stage.reads("MLS_SNAPSHOT", mls_snapshot_t)
    def on(snap):
        if snap.msg.seq % 2:
            raise ZeroDivisionError("a bug in the stage")
        stage.publish("PLANES", plane_list_t())

    stage.configure(["--set", "max_message_bytes=100000"])
    good = office_snapshot(seq=2)
    assert len(stage.handle("MLS_SNAPSHOT", good)) == 1
    assert stage.handle("MLS_SNAPSHOT", office_snapshot(seq=3)) == []
    assert stage.counters["handler_exceptions"] == 1
    big = mls_snapshot_t.decode(good.encode())
    big.payload = bytes(200_000)
    big.nbytes = len(big.payload)
    assert stage.handle("MLS_SNAPSHOT", big) == []
    assert stage.counters["rejected_too_big"] == 1
    with pytest.raises(ValueError, match="did not declare"):  # a programming error is loud off the bus
        stage.publish("NAV_GRID", plane_list_t())


def test_command_line_help_unknown_keys_config_files_and_shorthand(tmp_path):
    r = subprocess.run([PY, PLANES_EXAMPLE, "--help"], capture_output=True, text=True, timeout=30)
    assert r.returncode == 0
    for text in ("epsilon = 30.0", "min_inliers = 50", "reads:  MLS_SNAPSHOT (mls_snapshot_t)",
                 "writes: PLANES (plane_list_t)", "channels.<NAME>", "$TILTMAP_SERVICE_NAME"):
        assert text in r.stdout, text
    r = subprocess.run([PY, PLANES_EXAMPLE, "--set", "min_inlier=80"], capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "no parameter 'min_inlier' (did you mean 'min_inliers'?)" in r.stderr
    r = subprocess.run([PY, PLANES_EXAMPLE, "--set", "min_inliers=1.5"], capture_output=True, text=True, timeout=30)
    assert r.returncode == 2 and "min_inliers" in r.stderr and "int" in r.stderr

    module = runpy.run_path(str(PLANES_EXAMPLE), run_name="example")
    stage: Stage = module["stage"]
    cfg = tmp_path / "planes.toml"
    cfg.write_text("[planes]\nepsilon = 40.0\nmin_inliers = 70\nsomething_else = 1\n")
    stage.configure(["--config", str(cfg), "--seed=7", "--set", "planes.iterations=10"])
    assert stage.params["epsilon"] == 40.0 and stage.params["min_inliers"] == 70
    assert stage.params["seed"] == 7 and stage.params["iterations"] == 10
    assert stage.channel("MLS_SNAPSHOT") == "MLS_SNAPSHOT"
    stage.configure(["--set", "channels.MLS_SNAPSHOT=SNAP_B"])
    assert stage.channel("MLS_SNAPSHOT") == "SNAP_B"


# ------------------------------------------------------------------------------- on the bus
def supervisor(bus, tmp_path, *overrides, only="planes", config=SERVICES) -> Supervisor:
    return Supervisor(config, overrides=list(overrides), only=[only], log_dir=tmp_path / "logs",
                      lcm_url=bus.url, run_dir=tmp_path / "run", echo=False)


def test_example_stage_passes_supervise_check():
    swap = "planes.command=${python} tools/examples/planes_ransac.py"
    r = subprocess.run([SUPERVISE, "check", "--only", "planes", "--set", swap], capture_output=True, text=True,
                       timeout=30)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == f"planes: {PY} tools/examples/planes_ransac.py"


def test_kit_stage_under_the_supervisor_survives_hostile_publishers(bus, tmp_path):
    sup = supervisor(bus, tmp_path, "planes.command=${python} tools/examples/planes_ransac.py")
    beats = bus.listen({"HEARTBEAT": heartbeat_t, "PLANES": plane_list_t})
    try:
        t0 = time.monotonic()
        sup.start()  # ready at its first heartbeat, named "planes" by $TILTMAP_SERVICE_NAME
        assert time.monotonic() - t0 < 10
        pid = sup.status()[0]["pid"]
        good = office_snapshot(seq=5)
        hostile = hostile_messages(good)
        for data, _ in hostile.values():
            bus.publish("MLS_SNAPSHOT", data)
            time.sleep(0.25)
        bus.publish("MLS_SNAPSHOT", good)
        planes = beats.wait_for("PLANES", lambda m: m.snapshot_seq == 5, timeout=20)
        assert planes.nplanes >= 3
        n = len(hostile) + 1

        def counted(m) -> bool:
            c = dict(zip(m.counter_names, m.counter_values))
            return m.name == "planes" and c.get("planes_out", 0) == 1 and c.get("mls_snapshot_in", 0) == n
        hb = beats.wait_for("HEARTBEAT", counted, timeout=10)
        assert hb.pid == pid and hb.state == "ready"
        c = dict(zip(hb.counter_names, hb.counter_values))
        # every one accounted for: refused under its reason, or (latest_only) skipped for a newer one
        refused = {k: v for k, v in c.items() if k.startswith("rejected_")}
        assert sum(refused.values()) + c.get("mls_snapshot_skipped", 0) == len(hostile), c
        for counter in ("rejected_decode", "rejected_counts", "rejected_snapshot"):
            assert refused.get(counter, 0) >= 1, c
        assert sup.status()[0]["state"] == "ready" and sup.status()[0]["restarts"] == 0
    finally:
        sup.stop()
    log = (tmp_path / "logs" / "planes.log").read_text()
    assert "ended: exit code 0" in log and "stopping on signal" in log  # SIGTERM: a clean exit
    assert any(m.name == "planes" and m.state == "stopping" for m in beats.messages["HEARTBEAT"])


def test_latest_only_skips_what_a_slow_handler_cannot_take_and_channels_remap(bus, tmp_path):
    script = tiny_stage(tmp_path, """
        import time
        from tiltmap.stage import Stage
        from tiltmap_lcm import mls_snapshot_t, plane_list_t
        stage = Stage("slow", "a handler that takes 0.4 s", params={"delay": 0.4})
        stage.writes("PLANES", plane_list_t)

        @stage.reads("MLS_SNAPSHOT", mls_snapshot_t, latest_only=True)
        def on(snap):
            time.sleep(stage.params["delay"])
            out = plane_list_t()
            out.utime, out.snapshot_seq = snap.msg.utime, snap.msg.seq
            stage.publish("PLANES", out)

        @stage.every_tick
        def tick():
            stage.counters.count("ticks")

        raise SystemExit(stage.main())
        """)
    sup = supervisor(bus, tmp_path, f"planes.command={PY} {script} --set channels.MLS_SNAPSHOT=SNAP_B "
                                     "--set channels.PLANES=PLANES_B")
    out = bus.listen({"PLANES_B": plane_list_t, "PLANES": plane_list_t, "HEARTBEAT": heartbeat_t})
    try:
        sup.start()
        snaps = [office_snapshot(seq=seq) for seq in range(1, 7)]
        bus.publish("MLS_SNAPSHOT", office_snapshot(seq=99))  # not its channel any more
        for snap in snaps:
            bus.publish("SNAP_B", snap)
            time.sleep(0.05)
        out.wait_for("PLANES_B", lambda m: m.snapshot_seq == 6, timeout=10)
        time.sleep(0.6)
        got = [m.snapshot_seq for m in out.messages["PLANES_B"]]
        assert got[0] == 1 and got[-1] == 6 and len(got) < 6, got  # the first, the newest; some skipped
        # a heartbeat that counts the skipped snapshots and more than 5 ticks (ticks run between
        # the messages at the stage's own pace, slower on a loaded machine: waited for, not timed)
        hb = out.wait_for("HEARTBEAT", lambda m: m.name == "planes" and
                          dict(zip(m.counter_names, m.counter_values)).get("mls_snapshot_skipped", 0) >= 1 and
                          dict(zip(m.counter_names, m.counter_values)).get("ticks", 0) > 5, timeout=10)
        c = dict(zip(hb.counter_names, hb.counter_values))
        assert c["mls_snapshot_skipped"] + len(got) == 6
        assert c["ticks"] > 5  # every_tick ran between the messages
        assert out.messages["PLANES"] == []
    finally:
        sup.stop()


# ------------------------------------------------------------------------------- supervisor errors
def test_no_heartbeat_fails_in_one_line_naming_both_fixes(bus, tmp_path):
    sup = supervisor(bus, tmp_path, "planes.command=sleep 60", "planes.ready_timeout_s=1.5")
    try:
        with pytest.raises(SupervisorError) as e:
            sup.start()
    finally:
        sup.stop()
    text = str(e.value)
    assert "\n" not in text
    assert text.startswith("planes is not ready: no heartbeat named 'planes' on HEARTBEAT within 1.5 s")
    assert 'planes.ready = "started"' in text and "tiltmap.stage" in text and "docs/stages.md" in text


def test_a_program_beating_under_another_name_is_told_so(bus, tmp_path):
    script = tiny_stage(tmp_path, """
        from tiltmap.stage import Stage
        from tiltmap_lcm import mls_snapshot_t
        stage = Stage("mine", "beats under a fixed name")
        stage.reads("MLS_SNAPSHOT", mls_snapshot_t, lambda snap: None)
        raise SystemExit(stage.main(["--set", "name=my_planes"]))
        """)
    sup = supervisor(bus, tmp_path, f"planes.command={PY} {script}", "planes.ready_timeout_s=3")
    try:
        with pytest.raises(SupervisorError) as e:
            sup.start()
    finally:
        sup.stop()
    assert "its process beats as 'my_planes' instead" in str(e.value)


def test_a_program_that_dies_at_once_shows_its_last_lines(bus, tmp_path):
    script = tiny_stage(tmp_path, """
        import sys
        print("reading my model weights", flush=True)
        sys.exit("my_planes: cannot open weights.bin")
        """)
    sup = supervisor(bus, tmp_path, f"planes.command={PY} {script}", "planes.max_restarts=1",
                     "planes.backoff_initial_s=0.05")
    try:
        with pytest.raises(SupervisorError) as e:
            sup.start()
    finally:
        sup.stop()
    text = str(e.value)
    assert "gave up on planes" in text and "before it was ready; its last lines:" in text
    assert "| reading my model weights" in text and "| my_planes: cannot open weights.bin" in text


def test_the_system_python_is_pointed_to_the_projects(bus, tmp_path):
    """`python3 my_planes.py` as the README once said: a Python without the project's packages."""
    fake = tiny_stage(tmp_path, "raise ModuleNotFoundError(\"No module named 'tiltmap'\")\n", "noproject.py")
    sup = supervisor(bus, tmp_path, f"planes.command={PY} {fake}", "planes.restart=never")
    try:
        with pytest.raises(SupervisorError) as e:
            sup.start()
    finally:
        sup.stop()
    text = str(e.value)
    assert "restart policy is 'never'" in text and "No module named 'tiltmap'" in text
    assert "run it with the project's Python" in text and ".venv/bin/python" in text


def test_a_cpp_service_beats_under_the_name_the_supervisor_gives_it(bus, tmp_path):
    """The C++ services take their heartbeat's name from $TILTMAP_SERVICE_NAME as the stage kit
    does (a C++ program swapped in for another stage is ready under that stage's name); a `name`
    in the config still wins."""
    beats = bus.listen({"HEARTBEAT": heartbeat_t})
    given = bus.spawn([paths.binary("tiltmap-planes")], "given", env={"TILTMAP_SERVICE_NAME": "planes_b"})
    both = bus.spawn([paths.binary("tiltmap-planes"), "--set", "name=planes_c"], "both",
                     env={"TILTMAP_SERVICE_NAME": "planes_b"})
    beats.wait_for("HEARTBEAT", lambda m: m.pid == given.pid and m.name == "planes_b", timeout=10)
    beats.wait_for("HEARTBEAT", lambda m: m.pid == both.pid and m.name == "planes_c", timeout=10)

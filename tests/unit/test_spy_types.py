"""Headless proof that `make spy` (tools/spy = lcm-spy) decodes every channel: a small Java program,
run with the CLASSPATH tools/spy gives lcm-spy, finds the types the way lcm-spy does
(lcm.spy.LCMTypeDatabase: classpath scan, lookup by fingerprint), receives one message of every
tiltmap_lcm type published from Python on the isolated bus, decodes it with the class found, and
encodes it again: the bytes must be those sent."""
from __future__ import annotations

import importlib.util
import shutil
import subprocess
import time

import lcm
import pytest

from tiltmap import paths

_spec = importlib.util.spec_from_file_location("rt_samples", paths.REPO / "tests" / "lcm_roundtrip" / "samples.py")
samples = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(samples)

LCM_FILES = sorted(p.stem for p in (paths.REPO / "lcmtypes").glob("*.lcm"))

SPY_CHECK = r"""
import java.io.*;
import java.lang.reflect.*;
import java.util.*;
import lcm.lcm.*;
import lcm.spy.LCMTypeDatabase;

public class SpyCheck implements LCMSubscriber {
    final LCMTypeDatabase db = new LCMTypeDatabase();   // lcm-spy's own type lookup

    public synchronized void messageReceived(LCM lcm, String channel, LCMDataInputStream ins) {
        try {
            byte[] data = new byte[ins.available()];
            ins.readFully(data);
            long fingerprint = new DataInputStream(new ByteArrayInputStream(data)).readLong();
            Class<?> cls = db.getClassByFingerprint(fingerprint);
            if (cls == null) { System.out.println("UNKNOWN " + channel); System.out.flush(); return; }
            Object msg = cls.getConstructor(byte[].class).newInstance((Object) data);
            ByteArrayOutputStream bytes = new ByteArrayOutputStream();
            ((LCMEncodable) msg).encode(new DataOutputStream(bytes));
            Field first = cls.getFields()[0];
            System.out.println("DECODED " + channel + " " + cls.getName() + " "
                + Arrays.equals(bytes.toByteArray(), data) + " " + first.getName() + "=" + first.get(msg));
        } catch (Exception e) {
            System.out.println("ERROR " + channel + " " + e);
        }
        System.out.flush();
    }

    public static void main(String[] args) throws Exception {
        SpyCheck check = new SpyCheck();
        Field f = LCMTypeDatabase.class.getDeclaredField("classes");
        f.setAccessible(true);
        TreeSet<String> names = new TreeSet<>();
        for (Object c : ((Map<?, ?>) f.get(check.db)).values()) names.add(((Class<?>) c).getName());
        System.out.println("TYPES " + String.join(" ", names));
        LCM lcm = new LCM(args[0]);
        lcm.subscribe("SPY_.*", check);
        System.out.println("READY");
        System.out.flush();
        Thread.sleep(Long.parseLong(args[1]));
        System.exit(0);
    }
}
"""


@pytest.fixture(scope="module")
def spy_classpath():
    for tool in ("javac", "java"):
        assert shutil.which(tool), f"{tool} missing (make setup installs default-jdk-headless)"
    out = subprocess.run([str(paths.REPO / "tools" / "spy"), "--classpath"], capture_output=True, text=True,
                         timeout=30)
    assert out.returncode == 0, out.stderr
    cp = out.stdout.strip()
    assert cp.split(":")[0] == str(paths.types_jar()) and str(paths.lcm_jar()) in cp.split(":")
    jar_newer = paths.types_jar().stat().st_mtime
    stale = [p.name for p in (paths.REPO / "lcmtypes").glob("*.lcm") if p.stat().st_mtime > jar_newer]
    assert not stale, f"{paths.types_jar()} is older than {stale}: run `make lcmgen`"
    return cp


def test_spy_decodes_every_type_published_from_python(bus, tmp_path, spy_classpath):
    (tmp_path / "SpyCheck.java").write_text(SPY_CHECK)
    javac = subprocess.run(["javac", "-nowarn", "-cp", spy_classpath, "-d", str(tmp_path),
                            str(tmp_path / "SpyCheck.java")], capture_output=True, text=True, timeout=120)
    assert javac.returncode == 0, javac.stderr
    java = subprocess.Popen(["java", "-Djava.net.preferIPv4Stack=true", "-cp", f"{tmp_path}:{spy_classpath}",
                             "SpyCheck", bus.url, "20000"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True, env=bus.env)
    try:
        lines = []
        while True:
            line = java.stdout.readline()
            assert line, f"java ended: {''.join(lines)}"
            lines.append(line)
            if line.startswith("READY"):
                break
        found = next(l for l in lines if l.startswith("TYPES ")).split()[1:]
        assert sorted(found) == [f"tiltmap_lcm.{t}" for t in LCM_FILES], "the jar does not hold every type"

        types = samples.lcm_types()
        sent = {name: samples.sample(cls, 5).encode() for name, cls in types.items()}
        lc = lcm.LCM(bus.url)
        decoded: dict[str, str] = {}
        deadline = time.monotonic() + 15
        import threading
        got_lines: list[str] = []

        def reader():
            for l in java.stdout:
                got_lines.append(l)

        threading.Thread(target=reader, daemon=True).start()
        next_send = 0.0
        while len(decoded) < len(sent) and time.monotonic() < deadline:
            if time.monotonic() >= next_send:
                for name, data in sent.items():
                    if name not in decoded:
                        lc.publish(f"SPY_{name}", data)
                next_send = time.monotonic() + 1.0
            time.sleep(0.05)
            for l in list(got_lines):
                parts = l.split()
                if parts and parts[0] in ("DECODED", "UNKNOWN", "ERROR"):
                    decoded.setdefault(parts[1].removeprefix("SPY_"), l.strip())
        assert sorted(decoded) == sorted(sent), f"lcm-spy's lookup missed {set(sent) - set(decoded)}"
        for name, line in decoded.items():
            assert line.startswith(f"DECODED SPY_{name} tiltmap_lcm.{name} true "), line
        first = decoded["pose2d_t"].split()[-1]
        assert first == f"utime={types['pose2d_t'].decode(sent['pose2d_t']).utime}"
    finally:
        java.kill()
        java.wait(5)

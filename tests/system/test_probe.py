"""`tiltmap probe` against the emulated devices on pseudo-terminals: both found with what they say
about themselves, nothing moved and no setting changed; a silent port, the wrong device on the
laser's path, a port that answers random bytes, a path that is not a port — each reported, never a
crash; --write gives a service file that `tiltmap run --hardware --config FILE` maps the office
with."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from tiltmap import paths, probe
from tiltmap.devsim.testing import LocalDevices, spawn_devsim
from tiltmap.supervisor_config import load_service_set

PROBE = [sys.executable, "-m", "tiltmap.cli", "probe", "--no-scan"]


def port(path) -> probe.Port:
    return probe.list_ports([path], scan=False)[0]


@pytest.fixture
def devices(tmp_path):
    with LocalDevices(tmp_path) as d:
        yield d


class Pty:
    """A pseudo-terminal for the odd cases: silent (nothing ever written to the other end) or
    `garbage` (the other end writes random bytes all the time); its slave behind a link."""

    def __init__(self, link, garbage: bool = False):
        self.master, self.slave = os.openpty()
        os.symlink(os.ttyname(self.slave), link)
        self.stop = threading.Event()
        self.thread = None
        if garbage:
            self.thread = threading.Thread(target=self._noise, daemon=True)
            self.thread.start()

    def _noise(self):
        rng = np.random.default_rng(7)
        os.set_blocking(self.master, False)
        while not self.stop.is_set():
            try:
                os.read(self.master, 65536)        # what probe sends is swallowed
            except BlockingIOError:
                pass
            try:
                os.write(self.master, rng.integers(0, 256, 512, dtype=np.uint8).tobytes())
            except BlockingIOError:
                pass
            time.sleep(0.005)

    def close(self):
        self.stop.set()
        if self.thread:
            self.thread.join(2)
        os.close(self.master)
        os.close(self.slave)


def test_both_devices_found_with_their_identity_and_nothing_moved(devices):
    urg = probe.probe_port(port(devices.laser_link.path))
    ptu = probe.probe_port(port(devices.ptu_link.path))
    assert urg.kind == probe.URG, urg
    assert urg.info["PROD"] == "SOKUIKI Sensor URG-04LX" and urg.info["SERI"] == "H0000devsim"
    assert urg.info["FIRM"].startswith("3.4.03") and urg.info["DMAX"] == "5600"
    assert (urg.info["AMIN"], urg.info["AMAX"], urg.info["AFRT"]) == ("44", "725", "384")
    assert "URG-04LX" in urg.summary and "20..5600 mm" in urg.lines[0] and "44..725" in urg.lines[0]
    assert ptu.kind == probe.PTU, ptu
    assert ptu.info["version"].startswith("Pan-Tilt Controller")
    assert ptu.info["pan_resolution_arcsec"] == pytest.approx(46.2857)
    assert (ptu.info["pan_min_steps"], ptu.info["pan_max_steps"]) == (-12366, 12366)
    assert (ptu.info["tilt_min_steps"], ptu.info["tilt_max_steps"]) == (-3655, 2411)
    assert (ptu.info["tilt_base_speed"], ptu.info["tilt_accel"], ptu.info["tilt_upper_speed"],
            ptu.info["tilt_lower_speed"], ptu.info["tilt_speed"]) == (1000, 8000, 12000, 31, 2000)
    # queries only: no move, echo, feedback and execution modes as at power-up, the laser off
    emu = devices.ptu
    assert devices.counters.get("ptu_moves", 0) == 0
    assert all(ax.version == 0 and ax.target == 0 for ax in emu.axes.values())
    assert emu.echo and emu.verbose and emu.immediate and emu.limits
    assert not devices.urg.laser_on and devices.urg.stream is None and not devices.urg.tm_mode


def test_the_wrong_device_on_a_port_is_named_whatever_the_ports_name(tmp_path, devices):
    # the PTU where the URG is expected (a name the URG is tried first on), and the other way round
    (tmp_path / "ttyACM0").symlink_to(devices.ptu_link.path)
    (tmp_path / "ttyUSB0").symlink_to(devices.laser_link.path)
    on_acm = probe.probe_port(port(tmp_path / "ttyACM0"))
    on_usb = probe.probe_port(port(tmp_path / "ttyUSB0"))
    assert on_acm.kind == probe.PTU and on_usb.kind == probe.URG
    assert devices.counters.get("ptu_moves", 0) == 0


def test_silent_garbage_and_missing_ports_are_reported_not_raised(tmp_path):
    silent = Pty(tmp_path / "silent")
    noisy = Pty(tmp_path / "noisy", garbage=True)
    try:
        t0 = time.monotonic()
        found = {f.port.path.rsplit("/", 1)[-1]: f for f in probe.probe_all(
            probe.list_ports([tmp_path / "silent", tmp_path / "noisy", tmp_path / "gone", "/dev/null"], scan=False))}
        took = time.monotonic() - t0
    finally:
        silent.close()
        noisy.close()
    assert found["silent"].kind == probe.SILENT and "nothing answered" in found["silent"].summary
    assert found["noisy"].kind == probe.UNKNOWN and found["noisy"].info["bytes"] > 0
    assert "neither as a URG-04LX" in found["noisy"].summary
    assert found["gone"].kind == probe.ERROR and found["null"].kind == probe.ERROR
    assert took < 10, took


def test_cli_text_json_and_exit_codes(tmp_path, devices):
    silent = Pty(tmp_path / "silent")
    try:
        r = subprocess.run(PROBE + ["--port", str(devices.laser_link.path), "--port", str(tmp_path / "silent")],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 1, r.stdout + r.stderr           # no PTU among these
        assert "URG: SOKUIKI Sensor URG-04LX" in r.stdout and "nothing answered" in r.stdout
        assert "PTU-46: not found" in r.stdout
        r = subprocess.run(PROBE + ["--json", "--port", str(devices.laser_link.path), "--port",
                                    str(devices.ptu_link.path)], capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stdout + r.stderr
        kinds = [f["kind"] for f in json.loads(r.stdout)]
        assert kinds == ["urg", "ptu"]
        r = subprocess.run(PROBE + ["--write", str(tmp_path / "hw.toml"), "--port", str(devices.laser_link.path)],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 1 and "not written" in r.stderr and not (tmp_path / "hw.toml").exists()
    finally:
        silent.close()


def test_by_id_names_are_preferred_and_written(tmp_path, devices):
    by_id = tmp_path / "by-id"
    by_id.mkdir()
    (by_id / "usb-Hokuyo_Data_Flex_for_USB_URG-Series_USB_Driver-if00").symlink_to(
        os.path.realpath(devices.laser_link.path))
    (by_id / "usb-FTDI_FT232R_USB_UART_A900abcd-if00-port0").symlink_to(os.path.realpath(devices.ptu_link.path))
    ports = probe.list_ports([devices.laser_link.path, devices.ptu_link.path], by_id_dir=str(by_id), patterns=())
    assert [p.path for p in ports] == sorted(str(p) for p in by_id.iterdir())
    aliases = {p.path.rsplit("/", 1)[-1][:8]: p.aliases for p in ports}
    assert aliases == {"usb-Hoku": [str(devices.laser_link.path)], "usb-FTDI": [str(devices.ptu_link.path)]}
    findings = probe.probe_all(ports)
    urg, ptu = probe.chosen(findings)
    assert urg.port.path.endswith("URG-Series_USB_Driver-if00") and ptu.port.path.endswith("port0")
    out = tmp_path / "hw.toml"
    probe.write_hardware_config(out, urg, ptu)
    builtins = {"repo": str(paths.REPO), "run_dir": str(tmp_path / "run"), "scenes": str(paths.SCENES)}
    cfg = load_service_set(out, [], {}, builtins)
    assert cfg.vars["laser_port"] == urg.port.path and cfg.vars["ptu_port"] == ptu.port.path
    assert urg.port.path in cfg.get("laser_driver").argv and ptu.port.path in cfg.get("ptu_driver").argv
    template = load_service_set(probe.HARDWARE_TEMPLATE, [], {}, builtins)
    assert [s.name for s in cfg.services] == [s.name for s in template.services]
    assert cfg.get("sync").argv == template.get("sync").argv
    assert "URG-04LX, serial H0000devsim" in out.read_text()


def test_written_config_runs_the_pipeline_on_the_hardware_path(tmp_path, bus):
    """devsim as the two devices (its own bus: on the robot nothing simulates a pose), probe finds
    them, --write, then `tiltmap run --hardware --config FILE` maps the office."""
    from tiltmap.scene import Scene, sigma_of_range
    from tiltmap.testbus import Bus

    devbus = Bus(tmp_path / "devbus")
    (tmp_path / "dev").mkdir()
    try:
        _, laser, ptu = spawn_devsim(devbus, tmp_path / "dev", "--noise-scale", "0")
        hw = tmp_path / "hw.toml"
        r = subprocess.run(PROBE + ["--port", str(laser), "--port", str(ptu), "--write", str(hw)],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stdout + r.stderr
        out = tmp_path / "out"
        r = subprocess.run([str(paths.REPO / "tiltmap"), "run", "--hardware", "--config", str(hw), "--out", str(out)],
                           env=bus.env | {"TILTMAP_RUN_LCM_URL": bus.url}, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, f"{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    finally:
        devbus.close()
    summary = json.loads((out / "summary.json").read_text())
    assert 119 <= summary["scans"] <= 123 and summary["blocks"] > 3000, summary
    assert "floor" in [p["label"] for p in summary["planes"]]
    d = np.load(out / "points.npz")
    scene = Scene.load(paths.SCENES / "office.json")
    dist = scene.distance_to_surfaces(d["xyz"].astype(float))
    sigma = sigma_of_range(np.linalg.norm(d["xyz"] - d["origin"], axis=1))
    assert len(dist) > 60_000 and np.mean(dist <= 3 * sigma) >= 0.99

"""python -m tiltmap.laser_driver --port PATH [--baud N] [--config F] [--set k=v]"""
from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path

from tiltmap.config import Config, ConfigError, add_config_arguments, config_from_args
from tiltmap.service import Service
from tiltmap_lcm import laser_scan_t

from .driver import LaserDriver, LaserParams

DEFAULTS = Path(__file__).with_name("laser_driver.toml")


def params_from(config: Config, args) -> LaserParams:
    port = args.port or config.get("laser_port", "", str)
    if not port:
        raise ConfigError("laser_driver: no port (--port or laser_port)")
    mode = config.get("mode", "md", str).lower()
    if mode not in ("md", "gd"):
        raise ConfigError(f"laser_driver: mode must be md or gd, got {mode!r}")
    return LaserParams(
        port=port,
        baud=args.baud or config.get("baud", 115200, int),
        cluster=config.get("cluster", 1, int),
        interval=config.get("interval", 0, int),
        mode=mode,
        command_timeout_s=config.get("command_timeout_s", 0.3, float),
        tm_round_trips=config.get("tm_round_trips", 150, int),
        stall_timeout_s=config.get("stall_timeout_s", 1.0, float),
        backoff_min_s=config.get("backoff_min_s", 0.2, float),
        backoff_max_s=config.get("backoff_max_s", 2.0, float),
        latency_frames=config.get("latency_frames", 100, int),
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="laser_driver",
                                     description="Hokuyo URG-04LX (SCIP 2.0) -> LASER_SCAN")
    parser.add_argument("--port", help="serial device (overrides laser_port)")
    parser.add_argument("--baud", type=int, help="RS-232 bit rate (no effect over USB)")
    add_config_arguments(parser)
    args = parser.parse_args(argv)
    try:
        config = config_from_args(args, DEFAULTS)
        params = params_from(config, args)
    except ConfigError as e:
        print(e, file=sys.stderr)
        return 2
    service = Service("laser_driver", config)
    service.state = "starting"                 # "ready" once the sensor streams
    channel = config.get("laser_channel", "LASER_SCAN", str)
    seq = [0]

    def publish(scan: dict) -> None:
        msg = laser_scan_t()
        msg.utime = int(time.time() * 1e6)
        msg.seq = seq[0]
        seq[0] += 1
        msg.scan_start_utime = scan["scan_start_utime"]
        msg.device_time_ms = scan["device_time_ms"]
        msg.device_timestamp_raw = scan["device_timestamp_raw"]
        msg.scan_period_s = scan["scan_period_s"]
        msg.first_step = scan["first_step"]
        msg.last_step = scan["last_step"]
        msg.cluster = scan["cluster"]
        msg.ranges_mm = list(scan["ranges_mm"])
        msg.nranges = len(msg.ranges_mm)
        service.publish(channel, msg)
        service.counters.count("scans_published")

    driver = LaserDriver(params, publish, service.counters, service.log, service.stop_event)
    worker = threading.Thread(target=driver.run, name="laser", daemon=True)
    worker.start()

    def tick():
        service.state = driver.state
        service.detail = driver.detail

    code = service.run(on_tick=tick)
    worker.join(timeout=3)
    return code


if __name__ == "__main__":
    sys.exit(main())

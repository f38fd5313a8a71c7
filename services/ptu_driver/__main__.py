"""python -m tiltmap.ptu_driver --port PATH [--baud N] [--config F] [--set k=v]"""
from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path

from tiltmap.config import Config, ConfigError, add_config_arguments, config_from_args
from tiltmap.service import Service
from tiltmap.stage import RAW, Refused, decode_message
from tiltmap_lcm import error_t, ptu_command_t, ptu_motion_t, ptu_state_t

from .driver import PtuDriver, PtuParams

DEFAULTS = Path(__file__).with_name("ptu_driver.toml")


def params_from(config: Config, args) -> PtuParams:
    port = args.port or config.get("pantilt_port", "", str)
    if not port:
        raise ConfigError("ptu_driver: no port (--port or pantilt_port)")
    per_axis = lambda key: {"P": config.get(f"pan_{key}", 0, int), "T": config.get(f"tilt_{key}", 0, int)}
    return PtuParams(
        port=port,
        baud=args.baud or config.get("baud", 9600, int),
        reply_timeout_s=config.get("reply_timeout_s", 1.0, float),
        poll_hz=config.get("poll_hz", 10.0, float),
        state_hz=config.get("state_hz", 10.0, float),
        backoff_min_s=config.get("backoff_min_s", 0.2, float),
        backoff_max_s=config.get("backoff_max_s", 2.0, float),
        base_speed=per_axis("base_speed_steps_s"), accel=per_axis("accel_steps_s2"),
        upper_speed=per_axis("upper_speed_steps_s"), speed=per_axis("speed_steps_s"),
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="ptu_driver",
                                     description="Directed Perception PTU-46 <-> PTU_COMMAND / PTU_STATE / PTU_MOTION")
    parser.add_argument("--port", help="serial device (overrides pantilt_port)")
    parser.add_argument("--baud", type=int, help="bit rate (default 9600)")
    add_config_arguments(parser)
    args = parser.parse_args(argv)
    try:
        config = config_from_args(args, DEFAULTS)
        params = params_from(config, args)
    except ConfigError as e:
        print(e, file=sys.stderr)
        return 2
    service = Service("ptu_driver", config)
    service.state = "starting"                 # "ready" once the unit is initialised
    ch = {k: config.get(f"{k.lower()}_channel", k, str)
          for k in ("PTU_COMMAND", "PTU_STATE", "PTU_MOTION", "ERRORS")}

    def on_motion(m: dict) -> None:
        msg = ptu_motion_t()
        msg.utime = int(time.time() * 1e6)
        for k, v in m.items():
            setattr(msg, k, v)
        service.publish(ch["PTU_MOTION"], msg)

    def on_state(s: dict) -> None:
        msg = ptu_state_t()
        msg.utime = s["utime"] or int(time.time() * 1e6)
        msg.connected = s["connected"]
        msg.moving = s["moving"]
        for prefix, ax in (("pan", s["axes"]["P"]), ("tilt", s["axes"]["T"])):
            setattr(msg, f"{prefix}_steps", ax.position)
            setattr(msg, f"{prefix}_target_steps", ax.target)
            setattr(msg, f"{prefix}_rad", ax.position * ax.resolution_rad)
            setattr(msg, f"{prefix}_resolution_rad", ax.resolution_rad)
            setattr(msg, f"{prefix}_min_steps", ax.min_steps)
            setattr(msg, f"{prefix}_max_steps", ax.max_steps)
            setattr(msg, f"{prefix}_speed_steps_s", ax.speed)
            setattr(msg, f"{prefix}_base_speed_steps_s", ax.base)
            setattr(msg, f"{prefix}_accel_steps_s2", ax.accel)
            setattr(msg, f"{prefix}_upper_speed_steps_s", ax.upper)
        service.publish(ch["PTU_STATE"], msg)

    def on_error(cmd, code: int, reason: str) -> None:
        msg = error_t()
        msg.utime = int(time.time() * 1e6)
        msg.request_id = cmd.request_id
        msg.source = service.name
        msg.channel = ch["PTU_COMMAND"]
        msg.code = code
        msg.reason = reason
        service.publish(ch["ERRORS"], msg)

    driver = PtuDriver(params, service.counters, service.log, service.stop_event,
                       on_motion, on_state, on_error)

    def on_command(channel: str, data: bytes) -> None:
        try:
            cmd = decode_message(ptu_command_t, channel, data, RAW)
        except Refused as r:  # rejected_decode, rejected_counts, rejected_too_big
            service.reject(r.counter, str(r))
            return
        service.counters.count("commands_in")
        driver.commands.put(cmd)

    service.lc.subscribe(ch["PTU_COMMAND"], on_command)
    worker = threading.Thread(target=driver.run, name="ptu", daemon=True)
    worker.start()

    def tick():
        service.state = driver.state
        service.detail = driver.detail

    code = service.run(on_tick=tick)
    worker.join(timeout=3)
    return code


if __name__ == "__main__":
    sys.exit(main())

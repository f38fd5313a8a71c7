"""The stage kit: a pipeline stage in Python in a few lines (docs/stages.md).

    from tiltmap.stage import Stage
    from tiltmap_lcm import mls_snapshot_t, plane_list_t

    stage = Stage("planes", "my plane extractor", params={"epsilon": (30.0, "mm, inlier distance")})
    stage.writes("PLANES", plane_list_t)

    @stage.reads("MLS_SNAPSHOT", mls_snapshot_t, latest_only=True)
    def on_snapshot(snap):                      # a Snapshot: .msg, .body, .blocks (numpy columns)
        stage.publish("PLANES", find_planes(snap, stage.params["epsilon"]))

    if __name__ == "__main__":
        raise SystemExit(stage.main())

What the kit does so the stage does not have to:
- the command line the C++ services have: `--config FILE` (TOML), `--set key=value` (TOML value,
  else a string), `--key=value`, `--lcm-url`, and `--help` listing the parameters and channels;
  a `--set` of a parameter the stage does not declare is an error (a typo must not look like
  "no difference");
- the LCM loop on tiltmap.service.Service: heartbeats once a second under the name the supervisor
  gave it ($TILTMAP_SERVICE_NAME, else `--set name=...`, else the stage's own), counters, clean
  stop on SIGINT/SIGTERM;
- every message is hostile input (docs/design.md §2): a size bound, LCM's decode, every array
  checked against the count that sizes it, then the type's codec (tiltmap.snapshot for
  MLS_SNAPSHOT, tiltmap.nav_io for NAV_GRID); a refusal is counted and logged (log_once), and a
  handler that raises is counted as `handler_exceptions`; none of them stops the stage;
- `latest_only=True`: when messages come faster than the handler takes them, only the newest
  waiting one is handled and the others are counted as skipped (what the C++ planes stage does).

`stage.handle(channel, msg_or_bytes)` runs the same checks and handler without a bus and returns
what the handler published: tests and notebooks call a stage like a function.
"""
from __future__ import annotations

import argparse
import difflib
import os
import select
import sys
import textwrap
import time
import traceback
from dataclasses import dataclass
from typing import Any, Callable

from .config import Config, ConfigError, add_config_arguments, flatten, parse_value
from .service import Counters, Log, Service

DEFAULT_MAX_MESSAGE_BYTES = 64 << 20
MAX_QUEUE = 1000          # messages waiting for their handler; beyond, the oldest is dropped
DRAIN_BUDGET_S = 0.05     # the socket is emptied for at most this long before the handlers run
# Keys every stage understands besides its own parameters.
BUILTIN_KEYS = {
    "name": "the name in the heartbeat (default: $TILTMAP_SERVICE_NAME from the supervisor, else the stage's)",
    "lcm_url": "the bus (default: $LCM_DEFAULT_URL, else this host only, ttl=0)",
    "heartbeat_channel": "where the heartbeat goes (default HEARTBEAT)",
    "max_message_bytes": f"larger messages are refused (default {DEFAULT_MAX_MESSAGE_BYTES})",
    "channels.<NAME>": "the channel actually used for NAME (default: NAME itself)",
}


class Refused(ValueError):
    """A message the stage will not handle; `counter` is the heartbeat counter it is counted under."""

    def __init__(self, counter: str, why: str):
        super().__init__(why)
        self.counter = counter


# ------------------------------------------------------------------------------------- checks
def check_counts(msg: Any, where: str = "") -> None:
    """Every array of an LCM message has the length its count field says, recursively.

    LCM's Python decoder reads what the bytes hold: a `byte` array whose count lies comes out
    shorter (or, for a negative count, as the rest of the message) without any error, and the
    count and the array then disagree.  Raises Refused("rejected_counts", ...)."""
    cls = type(msg)
    slots = getattr(cls, "__slots__", None)
    dims = getattr(cls, "__dimensions__", None)
    if not slots or dims is None:
        return
    for name, dim in zip(slots, dims):
        value = getattr(msg, name)
        path = f"{where}{name}"
        if dim:
            _check_dims(msg, value, list(dim), path)
        elif hasattr(type(value), "__dimensions__"):
            check_counts(value, path + ".")


def _check_dims(owner: Any, value: Any, dims: list, path: str) -> None:
    want = dims[0] if isinstance(dims[0], int) else getattr(owner, dims[0])
    if not isinstance(want, int) or want < 0:
        raise Refused("rejected_counts", f"{path}: count {dims[0]} = {want!r} is not a size")
    if len(value) != want:
        raise Refused("rejected_counts", f"{path}: {len(value)} entries where {dims[0]} says {want}")
    for k, item in enumerate(value):
        if len(dims) > 1:
            _check_dims(owner, item, dims[1:], f"{path}[{k}]")
        elif hasattr(type(item), "__dimensions__"):
            check_counts(item, f"{path}[{k}].")


# ------------------------------------------------------------------------------------- codecs
@dataclass
class Snapshot:
    """An MLS_SNAPSHOT decoded by tiltmap.snapshot: the envelope, the block list, and its numpy
    columns (tiltmap.mls_io.columns: i, j, x, y, z, variance, height, hits, kind, flags, bottom,
    observed_z_min/max)."""
    msg: Any
    body: Any
    blocks: dict


@dataclass
class Grid:
    """A NAV_GRID decoded by tiltmap.nav_io: the message and its NavGrid (classes raster, geometry)."""
    msg: Any
    grid: Any


def snapshot_codec(msg) -> Snapshot:
    from . import mls_io
    from .snapshot import SnapshotError, decode_snapshot
    try:
        body = decode_snapshot(msg)
        return Snapshot(msg, body, mls_io.columns(body))
    except (SnapshotError, ValueError) as e:
        raise Refused("rejected_snapshot", str(e)) from e


def nav_grid_codec(msg) -> Grid:
    from .nav_io import NavGridError, decode_nav_grid
    try:
        return Grid(msg, decode_nav_grid(msg))
    except (NavGridError, ValueError) as e:
        raise Refused("rejected_grid", str(e)) from e


def _default_codecs() -> dict[type, Callable]:
    from tiltmap_lcm import mls_snapshot_t, nav_grid_t
    return {mls_snapshot_t: snapshot_codec, nav_grid_t: nav_grid_codec}


RAW = object()  # reads(..., codec=RAW): the handler gets the LCM message even for a type with a codec


def decode_message(lcm_type: type, channel: str, data: bytes, codec: Any = None,
                   limit: int = DEFAULT_MAX_MESSAGE_BYTES) -> Any:
    """The one check of an LCM message in Python (the stage kit's and the viewer's): its size, LCM's
    decode, the array counts, then the type's codec (`codec`: None for the type's default, RAW for
    none, or a function).  Returns the message (or what the codec made of it); raises
    Refused(counter, why) with one counter per kind of refusal: rejected_too_big, rejected_decode,
    rejected_counts, then the codec's (rejected_snapshot, rejected_grid) or rejected_invalid."""
    if len(data) > limit:
        raise Refused("rejected_too_big", f"{channel}: {len(data)} bytes, more than {limit}")
    try:
        msg = lcm_type.decode(data)
    except Exception as e:  # noqa: BLE001 - any failure to decode is a bad message
        raise Refused("rejected_decode", f"a message on {channel} does not decode as "
                                         f"{lcm_type.__name__}: {type(e).__name__}: {e}") from e
    try:
        check_counts(msg, f"{channel}: ")
    except Refused:
        raise
    except Exception as e:  # noqa: BLE001 - a field of an unexpected shape: refused all the same
        raise Refused("rejected_counts", f"{channel}: {type(e).__name__}: {e}") from e
    if codec is RAW:
        return msg
    if codec is None:
        codec = _default_codecs().get(lcm_type)
    if codec is None:
        return msg
    try:
        return codec(msg)
    except Refused:
        raise
    except Exception as e:  # noqa: BLE001 - a codec's complaint is a refusal, never a crash
        raise Refused("rejected_invalid", f"{channel}: {type(e).__name__}: {e}") from e


# ------------------------------------------------------------------------------------- the stage
@dataclass
class Input:
    channel: str              # the name the stage uses; the bus name is channels.<channel>
    lcm_type: type
    handler: Callable
    codec: Any
    latest_only: bool


@dataclass
class Param:
    default: Any
    help: str


class Stage:
    def __init__(self, name: str, description: str = "", params: dict[str, Any] | None = None,
                 tick_s: float = 0.05):
        """`params`: name -> default, or name -> (default, help); the default's type is the
        parameter's type (an int default accepts only integers, a float one any number)."""
        self.default_name = name
        self.name = name              # the heartbeat's name, once configured
        self.description = description
        self.tick_s = tick_s
        self.declared: dict[str, Param] = {}
        for key, spec in (params or {}).items():
            default, help_text = spec if isinstance(spec, tuple) else (spec, "")
            self.declared[key] = Param(default, help_text)
        self.inputs: dict[str, Input] = {}
        self.outputs: dict[str, type] = {}
        self.params: dict[str, Any] = {k: p.default for k, p in self.declared.items()}
        self.config: Config | None = None
        self.counters = Counters()
        self.log = Log(name)
        self.state = "ready"          # what the heartbeat says; "degraded" when something is wrong
        self.detail = ""
        self.service: Service | None = None
        self._queue: list[tuple[Input, bytes]] = []
        self._captured: list[tuple[str, Any]] | None = None
        self._on_tick: list[Callable[[], None]] = []

    # --- declaring --------------------------------------------------------------------------
    def reads(self, channel: str, lcm_type: type, handler: Callable | None = None, *, codec: Any = None,
              latest_only: bool = False):
        """Subscribes `handler(value)` to `channel`; value is codec(msg) (the type's codec by
        default, RAW for the plain message).  Used as a decorator when handler is None."""
        def register(fn: Callable) -> Callable:
            self.inputs[channel] = Input(channel, lcm_type, fn, codec, latest_only)
            return fn
        return register if handler is None else register(handler)

    def writes(self, channel: str, lcm_type: type) -> None:
        self.outputs[channel] = lcm_type

    def every_tick(self, fn: Callable[[], None]) -> Callable[[], None]:
        """fn() runs after the handlers, at least every tick_s (timeouts, periodic output)."""
        self._on_tick.append(fn)
        return fn

    # --- configuration ----------------------------------------------------------------------
    def _parser(self) -> argparse.ArgumentParser:
        lines = [textwrap.dedent(self.description).strip(), "", "parameters (--set KEY=VALUE, or --KEY=VALUE):"]
        for key, p in self.declared.items():
            lines.append(f"  {key} = {p.default!r}" + (f"  {p.help}" if p.help else ""))
        for key, what in BUILTIN_KEYS.items():
            lines.append(f"  {key}: {what}")
        lines.append("")
        lines.append("reads:  " + (", ".join(f"{c} ({i.lcm_type.__name__})" for c, i in self.inputs.items()) or "-"))
        lines.append("writes: " + (", ".join(f"{c} ({t.__name__})" for c, t in self.outputs.items()) or "-"))
        lines.append("")
        lines.append("A tiltmap stage (tiltmap.stage, docs/stages.md): heartbeats once a second, refuses and")
        lines.append("counts bad input, stops cleanly on SIGINT/SIGTERM.")
        parser = argparse.ArgumentParser(prog=self.default_name, formatter_class=argparse.RawDescriptionHelpFormatter,
                                         description="\n".join(lines))
        add_config_arguments(parser)  # --config, --set, --lcm-url: as every Python service has them
        return parser

    def _known(self, key: str) -> bool:
        return (key in self.declared or key in BUILTIN_KEYS or
                (key.startswith("channels.") and key[len("channels."):] in set(self.inputs) | set(self.outputs)))

    def _strip_name(self, key: str) -> str:
        """`planes.epsilon` means `epsilon` for a stage called planes (the C++ planes stage keeps its
        keys under [planes]; the same --set then works for both)."""
        for name in {self.default_name, os.environ.get("TILTMAP_SERVICE_NAME", "")} - {""}:
            if key.startswith(name + ".") and self._known(key[len(name) + 1:]):
                return key[len(name) + 1:]
        return key

    def configure(self, argv: list[str] | None = None) -> "Stage":
        """Parses the command line into self.config and self.params; ConfigError on a bad one.
        (SystemExit for --help, as argparse does.)"""
        args, rest = self._parser().parse_known_args(argv)
        sets = list(args.set)
        for item in rest:
            if item.startswith("--") and "=" in item:   # --key=value, as the C++ services take it
                sets.append(item[2:])
            else:
                raise ConfigError(f"unexpected argument {item!r} (see --help)")
        values: dict[str, Any] = {}
        origins: dict[str, str] = {}
        if args.config:
            import tomllib
            try:
                with open(args.config, "rb") as f:
                    values = flatten(tomllib.load(f))
            except (OSError, tomllib.TOMLDecodeError) as e:
                raise ConfigError(f"config {args.config}: {e}") from e
            values = {self._strip_name(k): v for k, v in values.items()}
            origins = {k: str(args.config) for k in values}
            for key in values:
                if not self._known(key):
                    self.log.warn(f"{args.config}: unknown key {key!r} ignored")
        for item in sets:
            key, eq, text = item.partition("=")
            key = self._strip_name(key.strip())
            if not eq:
                raise ConfigError(f"--set wants KEY=VALUE, got {item!r}")
            if not self._known(key):
                near = difflib.get_close_matches(key, list(self.declared), n=1)
                known = ", ".join(list(self.declared) + list(BUILTIN_KEYS)) or "-"
                raise ConfigError(f"no parameter {key!r}" + (f" (did you mean {near[0]!r}?)" if near else "")
                                  + f"; parameters: {known}")
            values[key] = parse_value(text.strip())
            origins[key] = f"--set {item}"
        if args.lcm_url:
            values["lcm_url"] = args.lcm_url
            origins["lcm_url"] = f"--lcm-url {args.lcm_url}"
        config = Config(values)
        if isinstance(getattr(config, "origins", None), dict):  # where each value came from, for its errors
            config.origins.update(origins)
        params = {}
        for key, p in self.declared.items():
            params[key] = config.get(key, p.default, type(p.default) if p.default is not None else None)
        self.config, self.params = config, params
        self.name = str(config.get("name", os.environ.get("TILTMAP_SERVICE_NAME") or self.default_name))
        self.log = Log(self.name)
        return self

    def channel(self, name: str) -> str:
        """The bus name of a channel the stage declared (channels.<name> remaps it)."""
        if self.config is None:
            return name
        return str(self.config.get(f"channels.{name}", name))

    # --- the message path -------------------------------------------------------------------
    def _decode(self, inp: Input, data: bytes) -> Any:
        limit = int(self.config.get("max_message_bytes", DEFAULT_MAX_MESSAGE_BYTES)) if self.config else \
            DEFAULT_MAX_MESSAGE_BYTES
        return decode_message(inp.lcm_type, inp.channel, data, inp.codec, limit)

    def _dispatch(self, inp: Input, value: Any) -> None:
        try:
            inp.handler(value)
        except Exception as e:  # noqa: BLE001 - a handler's bug is counted, the stage goes on
            self.counters.count("handler_exceptions")
            n = self.log.once("handler_exceptions", f"the {inp.channel} handler failed: {type(e).__name__}: {e}")
            if n == 1:
                self.log.error("".join(traceback.format_exception(e)).rstrip())

    def _receive(self, inp: Input, data: bytes) -> bool:
        """One message in: counted, checked, handed to the handler; refusals are counted.
        Returns False for a refused message."""
        self.counters.count(f"{inp.channel.lower()}_in")
        try:
            value = self._decode(inp, data)
        except Refused as r:
            self.counters.count(r.counter)
            self.log.once(r.counter, str(r))
            return False
        self._dispatch(inp, value)
        return True

    def publish(self, channel: str, msg: Any) -> None:
        """Publishes on a channel declared with writes(); the message must be of its type."""
        want = self.outputs.get(channel)
        if want is None:
            raise ValueError(f"{self.default_name}: publish on {channel!r}, which the stage did not declare "
                             f"with writes() (declared: {', '.join(self.outputs) or '-'})")
        if not isinstance(msg, want):
            raise TypeError(f"{self.default_name}: {channel} carries {want.__name__}, got {type(msg).__name__}")
        self.counters.count(f"{channel.lower()}_out")
        if self._captured is not None:
            self._captured.append((channel, msg))
            return
        if self.service is None:
            raise RuntimeError(f"{self.default_name}: publish before main() (use handle() without a bus)")
        self.service.publish(self.channel(channel), msg)

    def handle(self, channel: str, msg_or_bytes: Any) -> list[tuple[str, Any]]:
        """Without a bus: the message (or its bytes) through the same checks and handler; returns
        the (channel, message) pairs the handler published.  Refusals are counted as on the bus."""
        if self.config is None:
            self.configure([])
        inp = self.inputs[channel]
        data = msg_or_bytes if isinstance(msg_or_bytes, (bytes, bytearray)) else msg_or_bytes.encode()
        outer, self._captured = self._captured, []
        try:
            self._receive(inp, bytes(data))
            return self._captured
        finally:
            self._captured = outer

    # --- the loop ---------------------------------------------------------------------------
    def _enqueue(self, inp: Input, data: bytes) -> None:
        if len(self._queue) >= MAX_QUEUE:
            self._queue.pop(0)
            self.counters.count("dropped_overload")
            self.log.once("dropped_overload", f"{MAX_QUEUE} messages waiting: dropping the oldest")
        self._queue.append((inp, data))

    def _tick(self) -> None:
        # Everything already waiting first (bounded), so latest_only can see what is newest.
        fd = self.service.lc.fileno()
        deadline = time.monotonic() + DRAIN_BUDGET_S
        while time.monotonic() < deadline and select.select([fd], [], [], 0)[0]:
            self.service.lc.handle()
        queue, self._queue = self._queue, []
        done_latest: set[str] = set()
        for inp, data in queue:
            if self.service.stop_event.is_set():
                break
            if not inp.latest_only:
                self._receive(inp, data)
            elif inp.channel not in done_latest:
                # newest first: the newest message that passes the checks is handled, the older
                # ones are skipped; a hostile message sent last cannot push a good one out
                done_latest.add(inp.channel)
                waiting = [d for i, d in queue if i is inp]
                while waiting and not self._receive(inp, waiting.pop()):
                    pass
                for _ in waiting:
                    self.counters.count(f"{inp.channel.lower()}_in")
                    self.counters.count(f"{inp.channel.lower()}_skipped")
            self._beat()
        for fn in self._on_tick:
            try:
                fn()
            except Exception as e:  # noqa: BLE001
                self.counters.count("handler_exceptions")
                self.log.once("tick_exceptions", f"a tick function failed: {type(e).__name__}: {e}")
        self._beat()

    def _beat(self) -> None:
        self.service.state, self.service.detail = self.state, self.detail
        self.service.counters = self.counters
        self.service.heartbeat()

    def main(self, argv: list[str] | None = None) -> int:
        """Parses the command line, opens the bus, handles messages until SIGINT/SIGTERM.
        Returns the exit code: 0 on a clean stop, 2 for a bad command line or configuration."""
        try:
            self.configure(argv)
        except ConfigError as e:
            print(f"{self.default_name}: {e}", file=sys.stderr)
            return 2
        if not self.inputs:
            print(f"{self.default_name}: the stage reads no channel (declare one with reads())", file=sys.stderr)
            return 2
        config = Config(dict(self.config.values, name=self.name))
        self.service = Service(self.name, config)
        self.service.counters = self.counters
        self.log = self.service.log
        for inp in self.inputs.values():
            self.service.lc.subscribe(self.channel(inp.channel),
                                      lambda _ch, data, inp=inp: self._enqueue(inp, data))
        self.log.info(f"reads {', '.join(self.channel(c) for c in self.inputs)}; "
                      f"writes {', '.join(self.channel(c) for c in self.outputs) or '-'}")
        self.service.state = self.state
        return self.service.run(on_tick=self._tick, tick_s=self.tick_s)


__all__ = ["Stage", "Snapshot", "Grid", "Refused", "RAW", "check_counts", "snapshot_codec", "nav_grid_codec"]

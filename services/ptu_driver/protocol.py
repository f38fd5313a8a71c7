"""The one PTU-D46 ASCII protocol module (Directed Perception's command reference for the PTU-D46), used by the PTU
driver and by devsim's PTU-46 emulator.

Commands are `<letters>[<signed integer>]<delimiter>` (space, CR or LF), case-insensitive.
Replies: `*`, `* <result>`, `! <message>`, each ending CR LF; a reset prints `!T!T!P!P*`.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

DELIMITERS = b" \r\n"
EOL = b"\r\n"

# Every command the emulator understands; the driver only sends these.
AXIS_COMMANDS = {"P", "O", "S", "D", "A", "B", "U", "L", "N", "X", "R"}   # after P or T
PLAIN_COMMANDS = {"A", "I", "S", "H", "HP", "HT", "R", "RE", "RP", "RT", "RD", "L", "LE", "LD",
                  "EE", "ED", "E", "FV", "FT", "F", "V", "CI", "CV", "C", "DS", "DR", "DF", "O"}
POWER_COMMANDS = {"PM", "PH", "TM", "TH"}                                  # + one of R H L O


class PtuProtocolError(ValueError):
    """Bytes from the unit that are not a reply."""


@dataclass
class PtuCommand:
    name: str                 # upper-case letters, e.g. "PP", "TS", "A", "PMH" -> name "PM", arg "H"
    value: int | None = None  # the signed integer argument, None for a query
    letter: str = ""          # the power-mode letter of PM/PH/TM/TH

    @property
    def axis(self) -> str | None:
        """'P' or 'T' for per-axis commands, else None."""
        if len(self.name) == 2 and self.name[0] in "PT" and self.name[1] in AXIS_COMMANDS:
            return self.name[0]
        return None




def parse_command(text: bytes) -> PtuCommand:
    """One command without its delimiter.  Raises PtuProtocolError for an unknown one."""
    try:
        s = text.decode("ascii").strip().upper()
    except UnicodeDecodeError:
        raise PtuProtocolError(f"non-ASCII command {text!r}") from None
    if len(s) == 3 and s[:2] in POWER_COMMANDS and s[2] in "RHLO":
        return PtuCommand(s[:2], None, s[2])
    m = re.match(r"^([A-Z]+)([-+]?\d+)?$", s)
    if not m:
        raise PtuProtocolError(f"illegal command {s!r}")
    name, num = m.group(1), m.group(2)
    if len(name) == 2 and name[0] in "PT" and name[1] in AXIS_COMMANDS:
        pass
    elif (name in PLAIN_COMMANDS or name in POWER_COMMANDS) and num is None:
        pass
    else:
        raise PtuProtocolError(f"illegal command {s!r}")
    value = int(num) if num is not None else None
    if value is not None and abs(value) > 10_000_000:
        raise PtuProtocolError(f"value out of range {s!r}")
    return PtuCommand(name, value)


def split_commands(buffer: bytearray) -> list[bytes]:
    """Take every delimited command out of buffer (lone delimiters are ignored)."""
    out = []
    while True:
        k = next((i for i, c in enumerate(buffer) if c in DELIMITERS), -1)
        if k < 0:
            return out
        word = bytes(buffer[:k])
        del buffer[:k + 1]
        if word:
            out.append(word)


def command(name: str, value: int | None = None) -> bytes:
    """Host side: the bytes of one command, space-delimited like every driver."""
    return (name + ("" if value is None else str(int(value))) + " ").encode("ascii")


# --- replies -------------------------------------------------------------------------------
@dataclass
class PtuReply:
    ok: bool
    text: str                 # after '* ' or '! '
    raw: bytes = b""

    @property
    def value(self) -> int:
        """The first integer in the text (terse `* 557`, or verbose `* Current Pan position is
        557`, where the value is the first digit or '-', protocols.md C.4)."""
        return int(self._first_number(r"-?\d+"))

    @property
    def number(self) -> float:
        return float(self._first_number(r"-?\d+(?:\.\d+)?"))

    def _first_number(self, pattern: str) -> str:
        m = re.search(pattern, self.text)
        if not m:
            raise PtuProtocolError(f"no number in reply {self.text!r}")
        if len(m.group().lstrip("-").split(".")[0]) > 9:      # no PTU quantity needs 10 digits
            raise PtuProtocolError(f"number out of range in reply {self.text[:40]!r}")
        return m.group()


def parse_reply_line(line: bytes) -> PtuReply:
    """One line as read up to LF.  With echo on, the echoed command comes first: the reply is
    from the first '*' or '!' that starts a reply (a '!' followed by P/T and no space is a limit
    hit, kept in the text)."""
    try:
        s = line.decode("ascii", errors="strict").rstrip("\r\n")
    except UnicodeDecodeError:
        raise PtuProtocolError(f"non-ASCII reply {line[:40]!r}") from None
    k = min((i for i in (s.find("*"), s.find("!")) if i >= 0), default=-1)
    if k < 0:
        raise PtuProtocolError(f"not a reply: {s[:60]!r}")
    rest = s[k:]
    if rest.startswith("!") and not rest.startswith("! "):
        # `!T!T!P!P*` of a reset, or an asynchronous limit hit before the reply
        star = rest.rfind("*")
        if star >= 0 and "! " not in rest:
            return PtuReply(True, rest[:star].strip(), line)
        j = rest.find("! ")
        return PtuReply(False, rest[j + 2:].strip() if j >= 0 else rest, line)
    ok = rest[0] == "*"
    return PtuReply(ok, rest[1:].strip(), line)


# --- verbose texts (the emulator's, protocols.md B.2 / C.3; value first) -------------------
AXIS_NAME = {"P": "Pan", "T": "Tilt"}


def verbose_text(cmd: str, axis: str, value) -> str:
    n = AXIS_NAME[axis]
    return {
        "P": f"Current {n} position is {value}",
        "O": f"Target {n} position is {value}",
        "S": f"Target {n} speed is {value} positions/sec",
        "D": f"Current {n} speed is {value} positions/sec",
        "A": f"{n} acceleration is {value} positions/sec^2",
        "B": f"Current {n} base speed is {value} positions/sec",
        "U": f"Maximum {n} speed is {value} positions/sec",
        "L": f"Minimum {n} speed is {value} positions/sec",
        "N": f"Minimum {n} position is {value}",
        "X": f"Maximum {n} position is {value}",
        "R": f"{value} seconds arc per {n} position",
    }[cmd]

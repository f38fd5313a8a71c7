"""Linux process helpers: what /proc says about a process (state, parent, process group, a variable
of its environment), the tree of processes below one, the child-subreaper switch, a wait status in
words, and finding a program to run as execvp would.

They are apart from the supervisor (tiltmap.supervisor, which uses them to start services, tell
whose heartbeat is whose and leave no process behind) because they know nothing of services: each
answers one question about the processes of this machine, and can be tested on any child process.
Linux only (/proc, prctl).
"""
from __future__ import annotations

import collections
import ctypes
import errno
import os
import shutil
import signal
import subprocess
from pathlib import Path

PR_SET_CHILD_SUBREAPER = 36


def set_child_subreaper(on: bool = True) -> bool:
    """Orphaned descendants become our children instead of init's (Linux >= 3.4)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(PR_SET_CHILD_SUBREAPER, 1 if on else 0, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def describe_status(status: int) -> str:
    """A wait status (os.waitpid) in words: "exit code 3", "killed by SIGKILL"."""
    if os.WIFSIGNALED(status):
        sig = os.WTERMSIG(status)
        try:
            name = signal.Signals(sig).name
        except ValueError:
            name = str(sig)
        return f"killed by {name}"
    if os.WIFEXITED(status):
        return f"exit code {os.WEXITSTATUS(status)}"
    return f"status {status}"


def exit_code_of(status: int) -> int:
    """A wait status as subprocess reports it: the exit code, or -N when killed by signal N."""
    if os.WIFSIGNALED(status):
        return -os.WTERMSIG(status)
    return os.WEXITSTATUS(status) if os.WIFEXITED(status) else -1


def find_setpriv() -> str | None:
    """The setpriv program when it has --pdeathsig (util-linux), else None."""
    path = shutil.which("setpriv")
    if not path:
        return None
    try:
        out = subprocess.run([path, "--help"], capture_output=True, text=True, timeout=5).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    return path if "--pdeathsig" in out else None


SETPRIV = find_setpriv()


def resolve_program(name: str, path: str, cwd: str) -> str:
    """The executable a command runs, found as execvp would; OSError when there is none."""
    if "/" in name:
        full = name if os.path.isabs(name) else os.path.join(cwd, name)
        if not os.path.exists(full):
            raise FileNotFoundError(errno.ENOENT, "No such file or directory", name)
        if os.path.isdir(full) or not os.access(full, os.X_OK):
            raise PermissionError(errno.EACCES, "Permission denied (not an executable file)", name)
        return full
    found = shutil.which(name, path=path)
    if not found:
        raise FileNotFoundError(errno.ENOENT, "No such file or directory (not on PATH)", name)
    return found


# --- /proc -------------------------------------------------------------------------------------

def proc_stat(pid: int) -> tuple[str, int, int] | None:
    """(state, ppid, pgid) of a process, None if it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    rest = text[text.rfind(")") + 2:].split()
    return rest[0], int(rest[1]), int(rest[2])


def all_pids() -> list[int]:
    """Every process of this machine (of this pid namespace)."""
    return [int(d) for d in os.listdir("/proc") if d.isdigit()]


def has_env_entry(pid: int, entry: bytes) -> bool:
    """The process's environment holds `entry` (b"NAME=value"); False if it is gone or not ours."""
    try:
        return entry in Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
    except OSError:
        return False


def descendants(root: int) -> set[int]:
    """Every live process below `root` in the parent tree."""
    children: dict[int, list[int]] = collections.defaultdict(list)
    for pid in all_pids():
        st = proc_stat(pid)
        if st:
            children[st[1]].append(pid)
    out: set[int] = set()
    stack = [root]
    while stack:
        for c in children.get(stack.pop(), []):
            if c not in out:
                out.add(c)
                stack.append(c)
    return out

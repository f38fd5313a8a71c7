"""tiltmap.processes on real child processes: their /proc state, parent and group, their
environment, the tree below one, wait statuses in words, the child-subreaper switch, and
finding a program as execvp would."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from tiltmap import processes
from tiltmap.processes import (all_pids, describe_status, descendants, exit_code_of, has_env_entry, proc_stat,
                               resolve_program, set_child_subreaper)


def wait_for(predicate, timeout: float = 5.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.02)
    return predicate()


def gone_or_zombie(pid: int) -> bool:
    st = proc_stat(pid)
    return st is None or st[0] == "Z"


def comm_of(pid: int) -> str:
    try:
        with open(f"/proc/{pid}/comm") as f:
            return f.read().strip()
    except OSError:
        return ""


@pytest.fixture
def spawn():
    """Popen in a process group of its own; every group left is SIGKILLed and reaped at the end."""
    started: list[subprocess.Popen] = []

    def start(argv, **kw):
        p = subprocess.Popen(argv, stdin=subprocess.DEVNULL, process_group=0, **kw)
        started.append(p)
        return p

    yield start
    for p in started:
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        p.wait(timeout=5)


def test_proc_stat_of_a_child_then_its_zombie_then_nothing(spawn):
    child = spawn(["sleep", "30"])
    # R or D (paging in) just after exec; a sleep settles in S
    assert wait_for(lambda: (proc_stat(child.pid) or ("?",))[0] == "S"), proc_stat(child.pid)
    state, ppid, pgid = proc_stat(child.pid)
    assert ppid == os.getpid() and pgid == child.pid
    assert child.pid in all_pids() and os.getpid() in all_pids()
    os.killpg(child.pid, signal.SIGKILL)
    assert wait_for(lambda: (proc_stat(child.pid) or ("?",))[0] == "Z")  # dead, not yet reaped
    child.wait(timeout=5)
    assert proc_stat(child.pid) is None and child.pid not in all_pids()


def test_proc_stat_reads_a_command_name_with_spaces_and_parentheses(spawn, tmp_path):
    odd = tmp_path / "a b) (c"
    odd.symlink_to("/bin/sleep")
    child = spawn([str(odd), "30"])
    assert wait_for(lambda: comm_of(child.pid) == "a b) (c")
    state, ppid, pgid = proc_stat(child.pid)
    assert state in ("R", "S", "D") and ppid == os.getpid() and pgid == child.pid


def test_descendants_are_the_whole_tree_and_die_with_their_group(spawn):
    # sh -> (sh -> sleep) and sleep: two levels below the root, all in the root's group
    root = spawn(["sh", "-c", "sleep 30 & sh -c 'sleep 30; :' & wait"])
    assert wait_for(lambda: len(descendants(root.pid)) == 3), descendants(root.pid)
    tree = descendants(root.pid)
    children = {p for p in tree if proc_stat(p)[1] == root.pid}
    assert len(children) == 2 and len(tree - children) == 1  # the grandchild, found through its parent
    assert root.pid not in tree
    assert all(proc_stat(p)[2] == root.pid for p in tree)  # every one in the root's process group
    assert tree <= descendants(os.getpid())
    os.killpg(root.pid, signal.SIGKILL)
    root.wait(timeout=5)
    assert wait_for(lambda: all(gone_or_zombie(p) for p in tree))
    assert descendants(root.pid) == set()


def test_has_env_entry_matches_one_whole_entry(spawn):
    env = dict(os.environ, TILTMAP_TEST_MARK="abc123")
    child = spawn(["sleep", "30"], env=env)
    assert wait_for(lambda: has_env_entry(child.pid, b"TILTMAP_TEST_MARK=abc123"))
    assert not has_env_entry(child.pid, b"TILTMAP_TEST_MARK=abc")      # a prefix is not the entry
    assert not has_env_entry(child.pid, b"TILTMAP_TEST_MARK")
    assert not has_env_entry(os.getpid(), b"TILTMAP_TEST_MARK=abc123")
    os.killpg(child.pid, signal.SIGKILL)
    child.wait(timeout=5)
    assert not has_env_entry(child.pid, b"TILTMAP_TEST_MARK=abc123")   # gone: False, no error


@pytest.mark.parametrize("argv, words, code", [
    (["sh", "-c", "exit 0"], "exit code 0", 0),
    (["sh", "-c", "exit 3"], "exit code 3", 3),
    (["sh", "-c", "kill -KILL $$"], "killed by SIGKILL", -signal.SIGKILL),
    (["sh", "-c", "kill -TERM $$"], "killed by SIGTERM", -signal.SIGTERM),
])
def test_wait_status_in_words_and_as_subprocess_codes(argv, words, code):
    child = subprocess.Popen(argv)  # kept: a Popen collected while running reaps its process itself
    _, status = os.waitpid(child.pid, 0)
    child.returncode = exit_code_of(status)  # reaped here, as the supervisor tells its Popen
    assert describe_status(status) == words
    assert exit_code_of(status) == code
    assert subprocess.run(argv).returncode == code  # the same convention as subprocess


def test_subreaper_adopts_an_orphaned_grandchild():
    assert set_child_subreaper(True)
    try:
        # the child prints its background sleep's pid and exits: the sleep is orphaned
        out = subprocess.run(["sh", "-c", "sleep 30 >/dev/null 2>&1 & echo $!"], capture_output=True, text=True,
                             timeout=10).stdout
        orphan = int(out)
        try:
            assert wait_for(lambda: (proc_stat(orphan) or ("", 0, 0))[1] == os.getpid())
        finally:
            os.kill(orphan, signal.SIGKILL)
            assert os.waitpid(orphan, 0)[0] == orphan  # ours to reap
    finally:
        assert set_child_subreaper(False)


def test_resolve_program_as_execvp(tmp_path):
    sh = resolve_program("sh", os.environ.get("PATH", os.defpath), str(tmp_path))
    assert os.path.isabs(sh) and os.access(sh, os.X_OK)
    script = tmp_path / "run.sh"
    script.write_text("#!/bin/sh\n")
    with pytest.raises(PermissionError):
        resolve_program("./run.sh", "", str(tmp_path))  # not executable
    script.chmod(0o755)
    assert resolve_program("./run.sh", "", str(tmp_path)) == os.path.join(str(tmp_path), "./run.sh")
    assert resolve_program("run.sh", str(tmp_path), "/") == str(script)  # found on the given PATH
    with pytest.raises(PermissionError):
        resolve_program(str(tmp_path) + "/", "", "/")  # a directory
    with pytest.raises(FileNotFoundError):
        resolve_program("./missing", "", str(tmp_path))
    with pytest.raises(FileNotFoundError):
        resolve_program("no-such-program-tiltmap", str(tmp_path), str(tmp_path))


def test_setpriv_when_found_has_pdeathsig():
    if processes.SETPRIV is None:
        pytest.skip("no setpriv with --pdeathsig here")
    assert os.access(processes.SETPRIV, os.X_OK)
    out = subprocess.run([processes.SETPRIV, "--pdeathsig", "KILL", "--", sys.executable, "-c", "print('ok')"],
                         capture_output=True, text=True, timeout=10)
    assert out.returncode == 0 and out.stdout.strip() == "ok"

"""The repository stands on its own: nothing it tracks reads the team's brief folder beside the
clone, or the environment variable that used to point at it.  A user's clone has nothing beside it,
so a file that names either would fail there (CI proves the rest by running `make demo` and
`make test` in a fresh clone in an empty folder, .ci/run)."""
import subprocess

from tiltmap import paths

# Spelled in pieces so that this file does not name them itself.
FORBIDDEN = ("../" + "shared", "TILTMAP_" + "SHARED", "/work/" + "shared")
# The real recorded data's READMEs say where each file came from (their source and licence).
ALLOWED_PREFIXES = ("tests/data/real/",)


def tracked_files():
    out = subprocess.run(["git", "ls-files", "-z"], cwd=paths.REPO, check=True, capture_output=True).stdout
    return [f for f in out.decode().split("\0") if f]


def test_no_tracked_file_reads_anything_beside_the_clone():
    offenders = []
    for name in tracked_files():
        if name.startswith(ALLOWED_PREFIXES):
            continue
        path = paths.REPO / name
        if not path.is_file():
            continue
        data = path.read_bytes()
        if b"\0" in data[:8192]:  # binary (logs, pictures)
            continue
        text = data.decode("utf-8", "replace")
        for lineno, line in enumerate(text.splitlines(), 1):
            for word in FORBIDDEN:
                if word in line:
                    offenders.append(f"{name}:{lineno}: {line.strip()[:120]}")
    assert not offenders, "tracked files that name what is not in a clone:\n" + "\n".join(offenders)


def test_the_scenes_and_vectors_are_in_the_repository():
    assert paths.SCENES.is_relative_to(paths.REPO) and paths.VECTORS.is_relative_to(paths.REPO)
    for name in ("office.json", "corridor.json", "README.md"):
        assert (paths.SCENES / name).is_file(), name
    for name in ("kinematics.json", "tilt_profile.json", "README.md"):
        assert (paths.VECTORS / name).is_file(), name
    assert (paths.REPO / "docs" / "design.md").is_file()
    tracked = set(tracked_files())
    for f in ("scenes/office.json", "scenes/corridor.json", "tests/vectors/kinematics.json",
              "tests/vectors/tilt_profile.json"):
        assert f in tracked, f"{f} is not tracked by git: a clone would not have it"

"""Where things are: the repository, the build tree, the LCM install.  `python -m tiltmap.paths KEY`
prints one of them for the Makefile and shell tools."""
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
BUILD = REPO / "build"
CMAKE_BUILD = BUILD / "cmake"
BIN = CMAKE_BUILD / "bin"
SCENES = REPO / "scenes"            # the reference scenes (scenes/README.md: the format)
VECTORS = REPO / "tests" / "vectors"  # independent kinematics and tilt-profile cases


def lcm_prefix() -> Path:
    """The lcm wheel's install prefix (it ships lib/, include/, share/java and the CMake config)."""
    import lcm
    return Path(lcm.__file__).resolve().parent.parent


def lcm_jar() -> Path:
    return lcm_prefix() / "share" / "java" / "lcm.jar"


def types_jar() -> Path:
    return BUILD / "lcmgen" / "tiltmap_lcm.jar"


def binary(name: str) -> Path:
    """A C++ service or tool built by CMake."""
    return BIN / name


if __name__ == "__main__":
    key = sys.argv[1]
    value = {"lcm_prefix": lcm_prefix, "lcm_jar": lcm_jar, "types_jar": types_jar,
             "repo": lambda: REPO, "bin": lambda: BIN}[key]()
    print(value)

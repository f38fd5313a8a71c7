// The project's version, one source: pyproject.toml's `version`, which the root CMakeLists.txt
// reads and passes to this file alone (so a new version recompiles one file).
#include "tiltmap/config.h"

#ifndef TILTMAP_VERSION
#define TILTMAP_VERSION "unknown"
#endif

namespace tiltmap {
const char* project_version() { return TILTMAP_VERSION; }
}  // namespace tiltmap

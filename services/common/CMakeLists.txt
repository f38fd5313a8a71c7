# Code every C++ service shares: config (TOML + command line), the LCM bus, heartbeats, logging,
# zlib helpers, the service loop, atomic file writes.
# Header only, for the bus-free cores too: which fast paths this build has (tiltmap/simd.h).
add_library(tiltmap_simd INTERFACE)
target_include_directories(tiltmap_simd INTERFACE ${CMAKE_CURRENT_SOURCE_DIR})

add_library(tiltmap_common STATIC
  atomic_file.cc
  config.cc
  heartbeat.cc
  log.cc
  service.cc
  snapshot.cc
  version.cc
  zlib_codec.cc)
# The project's version (TILTMAP_VERSION, read from pyproject.toml by the root CMakeLists.txt) is
# compiled into version.cc only: a new version recompiles that one file.
set_source_files_properties(version.cc PROPERTIES COMPILE_DEFINITIONS "TILTMAP_VERSION=\"${TILTMAP_VERSION}\"")
target_include_directories(tiltmap_common PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(tiltmap_common PUBLIC tiltmap_lcm PkgConfig::TOMLPP ZLIB::ZLIB)

tiltmap_add_test(common_test config_test.cc seq_gaps_test.cc zlib_codec_test.cc LIBS tiltmap_common)

# tools/examples: the C++ example consumer of NAV_GRID. It links lcm-cpp (through the generated
# headers' target) and zlib only, none of the project's libraries: what a module of another lab
# needs to read the grid.
add_executable(tiltmap-example-nav-grid-consumer nav_grid_consumer.cc)
target_link_libraries(tiltmap-example-nav-grid-consumer PRIVATE tiltmap_lcm ZLIB::ZLIB)
# --version prints the project's version (read from pyproject.toml by the root CMakeLists.txt).
target_compile_definitions(tiltmap-example-nav-grid-consumer PRIVATE TILTMAP_VERSION="${TILTMAP_VERSION}")

# projection2d: the MLS map projected to a 2D navigation grid sized to the robot (docs/design.md §6).
find_package(mrpt-maps REQUIRED)

# The library: projection (no LCM, no MRPT), the NAV_GRID codec (MRPT's grid, zlib) and the
# snapshot decoder that reuses its buffers.
add_library(tiltmap_projection2d STATIC projection.cc nav_grid_codec.cc snapshot_decoder.cc)
target_include_directories(tiltmap_projection2d PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(tiltmap_projection2d PUBLIC tiltmap_common mrpt::maps)
# The reachable ground's growth is the stage's hot loop: -O3 takes about a tenth off its time
# (bench/projection2d), in the Release build only.
set_source_files_properties(projection.cc PROPERTIES COMPILE_OPTIONS "$<$<CONFIG:Release>:-O3>")

add_executable(tiltmap-projection2d main.cc)
target_link_libraries(tiltmap-projection2d PRIVATE tiltmap_projection2d)

tiltmap_add_test(projection2d_test projection_test.cc nav_grid_codec_test.cc LIBS tiltmap_projection2d)

# tiltmap-octomap-reader: reads a .bt with liboctomap itself (no tiltmap code), for
# tests/unit/test_export_formats.py to judge the map.bt a run writes.
find_package(octomap QUIET)
if(octomap_FOUND)
  add_executable(tiltmap-octomap-reader octomap_reader.cc)
  target_include_directories(tiltmap-octomap-reader PRIVATE ${OCTOMAP_INCLUDE_DIRS})
  target_link_libraries(tiltmap-octomap-reader PRIVATE ${OCTOMAP_LIBRARIES})
endif()

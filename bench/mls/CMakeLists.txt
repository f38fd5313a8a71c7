# The MLS benchmark: the map library against OctoMap on the same recorded points (bench/mls/run).
find_package(octomap QUIET)
if(octomap_FOUND)
  add_executable(tiltmap-mls-bench mls_bench.cc)
  target_include_directories(tiltmap-mls-bench PRIVATE ${OCTOMAP_INCLUDE_DIRS})
  target_link_libraries(tiltmap-mls-bench PRIVATE mls_grid tiltmap_common tiltmap_lcm ${OCTOMAP_LIBRARIES})
else()
  message(WARNING "octomap not found: tiltmap-mls-bench is not built")
endif()

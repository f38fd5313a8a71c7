# tiltmap-octomap-export: a run's points.pcd (points with per-point viewpoints) as an OctoMap
# binary tree, map.bt (tools/tiltmap/export_formats.py runs it).  Without liboctomap the run
# leaves map.bt out with a warning, so a missing library only skips this target.
find_package(octomap QUIET)
if(octomap_FOUND)
  add_executable(tiltmap-octomap-export octomap_export.cc pcd_points.cc)
  target_include_directories(tiltmap-octomap-export PRIVATE ${OCTOMAP_INCLUDE_DIRS})
  target_link_libraries(tiltmap-octomap-export PRIVATE ${OCTOMAP_LIBRARIES})
else()
  message(WARNING "octomap not found: tiltmap-octomap-export is not built (runs leave map.bt out)")
endif()

# rawlog-to-pcd: 3D observations of an MRPT rawlog (RGB-D, Velodyne) as PCD files with the sensor
# origin as VIEWPOINT, for `tiltmap import` (and to make the committed real-scan test data).
find_package(mrpt-obs QUIET)
find_package(mrpt-maps QUIET)
if(mrpt-obs_FOUND AND mrpt-maps_FOUND)
  add_executable(tiltmap-rawlog-to-pcd rawlog_to_pcd.cc)
  target_link_libraries(tiltmap-rawlog-to-pcd PRIVATE mrpt::obs mrpt::maps)
endif()

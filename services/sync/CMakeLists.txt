# sync: laser scans to world points (per-beam tilt, DH kinematics) and the sweeps (docs/design.md §4).
add_library(tiltmap_sync_core STATIC
  tilt_profile.cc
  axis_history.cc
  pose_history.cc
  kinematics.cc
  calibration.cc
  scan_converter.cc)
target_include_directories(tiltmap_sync_core PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(tiltmap_sync_core PUBLIC Eigen3::Eigen PRIVATE tiltmap_simd)
target_compile_options(tiltmap_sync_core PRIVATE -O3)

# The scan queue and the sweep controller: no bus either (callbacks out; the log and the atomic
# state file of tiltmap_common).
add_library(tiltmap_sync_control STATIC scan_queue.cc sweep_controller.cc)
target_link_libraries(tiltmap_sync_control PUBLIC tiltmap_sync_core PRIVATE tiltmap_common)

# The process: the bus around them.
add_executable(tiltmap-sync sync_main.cc sync_process.cc sync_options.cc)
target_link_libraries(tiltmap-sync PRIVATE tiltmap_sync_control tiltmap_common)

tiltmap_add_test(sync_test tilt_profile_test.cc kinematics_test.cc scan_converter_test.cc
  calibration_test.cc scan_queue_test.cc sweep_controller_test.cc LIBS tiltmap_sync_control)

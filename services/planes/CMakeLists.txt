# planes: plane extraction on MLS snapshots (docs/design.md §6).  The library knows nothing of LCM; the
# process tiltmap-planes is the thin layer around it.
find_package(Threads REQUIRED)
# LCM's generated C++ decodes doubles through int64_t pointers (lcm_coretypes.h); with strict
# aliasing GCC -O2 can drop those stores (a pose2d_t decoded into a value-initialised message reads
# back zeros).  Until the project sets this for everyone, the planes targets do.
add_compile_options(-fno-strict-aliasing)

add_library(tiltmap_planes STATIC block_normals.cc plane_detector.cc)
target_include_directories(tiltmap_planes PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(tiltmap_planes PUBLIC Eigen3::Eigen PRIVATE tiltmap_simd)

add_library(tiltmap_planes_io STATIC planes_io.cc)
target_include_directories(tiltmap_planes_io PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(tiltmap_planes_io PUBLIC tiltmap_planes tiltmap_common PRIVATE mls_checkpoint)

add_executable(tiltmap-planes planes_main.cc)
target_link_libraries(tiltmap-planes PRIVATE tiltmap_planes_io Threads::Threads)

tiltmap_add_test(planes_test plane_detector_test.cc planes_io_test.cc LIBS tiltmap_planes_io)

# The planes benchmark: our extraction (similar-normal and original test) against CGAL's Efficient
# RANSAC on the same blocks and normals (bench/planes/run drives it and judges by the scene).
find_package(CGAL QUIET)
add_compile_options(-fno-strict-aliasing)  # see services/planes/CMakeLists.txt
if(CGAL_FOUND)
  add_executable(tiltmap-planes-bench planes_bench.cc)
  target_link_libraries(tiltmap-planes-bench PRIVATE tiltmap_planes_io CGAL::CGAL)
else()
  message(STATUS "planes bench: CGAL not found, tiltmap-planes-bench not built")
endif()

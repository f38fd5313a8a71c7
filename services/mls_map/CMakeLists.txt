# mls_map: the MLS grid as a plain library (no bus), its wire/disk codecs, the server process.
add_library(mls_grid STATIC mls_grid.cc)
target_link_libraries(mls_grid PRIVATE tiltmap_simd)
target_include_directories(mls_grid PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})

# The checkpoint file's one C++ codec, a library of its own: the planes stage reads checkpoints too.
add_library(mls_checkpoint STATIC checkpoint.cc)
target_include_directories(mls_checkpoint PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(mls_checkpoint PUBLIC tiltmap_common ZLIB::ZLIB)

add_library(mls_io STATIC block_list.cc)
target_link_libraries(mls_io PUBLIC mls_grid mls_checkpoint tiltmap_common ZLIB::ZLIB)

add_executable(tiltmap-mls-map mls_map_main.cc map_server.cc replay.cc)
target_link_libraries(tiltmap-mls-map PRIVATE mls_io tiltmap_common)

tiltmap_add_test(mls_map_test ray_traversal_test.cc mls_grid_test.cc block_list_test.cc checkpoint_test.cc
  LIBS mls_io)

# The projection2d benchmark driver: the office map projected, the whole stage timed (bench/projection2d/run).
add_executable(tiltmap-projection2d-bench bench_main.cc)
target_link_libraries(tiltmap-projection2d-bench PRIVATE tiltmap_projection2d)

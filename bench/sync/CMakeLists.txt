# sync's conversion benchmark (bench/sync/run prints its figures).
add_executable(tiltmap-sync-bench bench_sync.cc)
target_link_libraries(tiltmap-sync-bench PRIVATE tiltmap_sync_core tiltmap_common tiltmap_lcm)
target_compile_options(tiltmap-sync-bench PRIVATE -O3)

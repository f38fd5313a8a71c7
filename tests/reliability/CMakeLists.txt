# Reliability fuzz drivers.  Built only in the sanitized tree:
#   cmake -S . -B build/sanitize -G Ninja -DTILTMAP_SANITIZE=ON -DCMAKE_BUILD_TYPE=RelWithDebInfo ...
# so the normal build never compiles them.
if(NOT TILTMAP_SANITIZE)
  return()
endif()
# Bounded random/mutated inputs for every decoder a hostile LCM publisher can reach in-process:
# the generated decode() of every tiltmap_lcm type, the snapshot codec and zlib.
add_executable(tiltmap-fuzz-decoders fuzz_decoders.cc)
target_link_libraries(tiltmap-fuzz-decoders PRIVATE tiltmap_common)
# Keep going after a UBSan report (each is logged and counted by the test) instead of aborting at
# the first one, so one run lists every decoder that misbehaves.
target_compile_options(tiltmap-fuzz-decoders PRIVATE -fsanitize-recover=undefined)

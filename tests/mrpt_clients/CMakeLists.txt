# Independent clients for devsim's emulators: MRPT's own drivers (Debian libmrpt-hwdrivers),
# not ours, so they prove the emulators speak the real protocols.  Driven by
# tests/system/test_devsim_mrpt.py.  Skipped quietly when MRPT's hwdrivers are not installed.
find_package(mrpt-hwdrivers QUIET)
if(mrpt-hwdrivers_FOUND)
  add_executable(tiltmap-mrpt-clients mrpt_clients.cc)
  target_link_libraries(tiltmap-mrpt-clients PRIVATE mrpt::hwdrivers)
  set_target_properties(tiltmap-mrpt-clients PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)
endif()

# services/nav: MRPT's own navigation on the bus (planner + reactive navigator on NAV_GRID).
find_package(mrpt-nav REQUIRED)
find_package(mrpt-maps REQUIRED)

add_library(tiltmap_nav STATIC nav_core.cc)
target_include_directories(tiltmap_nav PUBLIC ${CMAKE_CURRENT_SOURCE_DIR})
target_link_libraries(tiltmap_nav PUBLIC mrpt::nav mrpt::maps)
# A relative nav.reactive_ini not in the working directory is looked for among the shipped examples.
target_compile_definitions(tiltmap_nav PRIVATE TILTMAP_NAV_INI_DIR="${CMAKE_CURRENT_SOURCE_DIR}")

add_executable(tiltmap-nav-offline nav_offline.cc)
target_link_libraries(tiltmap-nav-offline PRIVATE tiltmap_nav)
target_compile_definitions(tiltmap-nav-offline PRIVATE TILTMAP_VERSION="${TILTMAP_VERSION}")

add_executable(tiltmap-nav main.cc)
target_link_libraries(tiltmap-nav PRIVATE tiltmap_nav tiltmap_projection2d tiltmap_common)

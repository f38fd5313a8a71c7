# tiltmap: one CMake project, one target per C++ service (docs/design.md §1).
cmake_minimum_required(VERSION 3.20)
project(tiltmap CXX C)

# The project's version has one source, pyproject.toml's `version` (Python reads it there too);
# the services print it for --version (services/common/version.cc).
file(STRINGS ${CMAKE_SOURCE_DIR}/pyproject.toml TILTMAP_VERSION_LINES REGEX "^version *= *\"[^\"]+\"")
list(GET TILTMAP_VERSION_LINES 0 TILTMAP_VERSION_LINE)
string(REGEX REPLACE "^version *= *\"([^\"]+)\".*" "\\1" TILTMAP_VERSION "${TILTMAP_VERSION_LINE}")
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/pyproject.toml)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
set(CMAKE_CXX_FLAGS_RELEASE "-O2 -DNDEBUG")
add_compile_options(-Wall -Wextra -Wno-unused-parameter)
# The same numbers on every x86-64 machine: the converter's kernel has AVX2 and AVX-512 clones chosen
# at run time (target_clones), and with contraction a clone fuses a*b+c into one FMA, rounding once
# where the scalar path rounds twice: the replay digests then depended on the CPU that ran them.
add_compile_options(-ffp-contract=off)
# lcm-gen's C++ decoders reinterpret the bytes of doubles through integer pointers; at -O2 GCC's
# strict aliasing can silently break them (a decoded pose2d_t read back as zeros).
add_compile_options(-fno-strict-aliasing)
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)

# OFF builds the plain C++ twin of every fast path only (services/common/tiltmap/simd.h): make test
# builds that tree's unit tests too, and an ARM board gets the same code.
option(TILTMAP_SIMD "SSE2/AVX fast paths and x86-64 inline assembly where they exist" ON)
if(NOT TILTMAP_SIMD)
  add_compile_definitions(TILTMAP_NO_SIMD)
endif()

option(TILTMAP_SANITIZE "Build with AddressSanitizer and UBSan (for the fuzz drivers)" OFF)
if(TILTMAP_SANITIZE)
  # vptr is off: UBSan's vptr check flags lcm-cpp-impl.hpp's callback cast, a false positive.
  add_compile_options(-fsanitize=address,undefined -fno-sanitize=vptr -fno-omit-frame-pointer -fno-sanitize-recover=all)
  add_link_options(-fsanitize=address,undefined)
endif()

# LCM comes from the pinned lcm wheel in .venv (it ships the library and its CMake config).
set(LCM_PREFIX "" CACHE PATH "install prefix of the lcm wheel (python -m tiltmap.paths lcm_prefix)")
find_package(lcm REQUIRED PATHS ${LCM_PREFIX}/lib/lcm/cmake NO_DEFAULT_PATH)
set(CMAKE_BUILD_RPATH "${LCM_PREFIX}/lib")

find_package(Eigen3 3.3 REQUIRED NO_MODULE)
find_package(ZLIB REQUIRED)
find_package(GTest REQUIRED)
find_package(PkgConfig REQUIRED)
pkg_check_modules(TOMLPP REQUIRED IMPORTED_TARGET tomlplusplus)

enable_testing()
include(GoogleTest)

# tiltmap_add_test(name sources... LIBS libs...): a gtest binary registered with ctest.
function(tiltmap_add_test name)
  cmake_parse_arguments(T "" "" "LIBS" ${ARGN})
  add_executable(${name} ${T_UNPARSED_ARGUMENTS})
  target_link_libraries(${name} PRIVATE ${T_LIBS} GTest::gtest GTest::gtest_main)
  gtest_discover_tests(${name} WORKING_DIRECTORY ${CMAKE_SOURCE_DIR} DISCOVERY_TIMEOUT 30)
endfunction()

add_subdirectory(lcmtypes)
add_subdirectory(services/common)
# Every folder one level under services/, tools/, bench/ and tests/ with a CMakeLists.txt is a
# part of the build (a service, a tool, a benchmark, a test program).
file(GLOB PART_LISTS CONFIGURE_DEPENDS
  ${CMAKE_SOURCE_DIR}/services/*/CMakeLists.txt ${CMAKE_SOURCE_DIR}/tools/*/CMakeLists.txt
  ${CMAKE_SOURCE_DIR}/bench/*/CMakeLists.txt ${CMAKE_SOURCE_DIR}/tests/*/CMakeLists.txt)
list(SORT PART_LISTS)
foreach(list_file ${PART_LISTS})
  get_filename_component(dir ${list_file} DIRECTORY)
  if(NOT dir STREQUAL "${CMAKE_SOURCE_DIR}/services/common")
    add_subdirectory(${dir})
  endif()
endforeach()

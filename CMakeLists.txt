cmake_minimum_required(VERSION 3.20)
project(pb4u VERSION 0.1.0 LANGUAGES C CXX
        DESCRIPTION "Resolution-adaptive garment simulation with a propagation-before-update graph network")

# ---- options ---------------------------------------------------------------
option(PB4U_BUILD_TESTS "Build the Catch2 tests" ON)
option(PB4U_BUILD_PYTHON "Build the pb4u_cpp Python extension" ON)
option(PB4U_BUILD_TOOLS "Build the pb4u_sim command-line tool" ON)
option(PB4U_USE_OPENMP "Parallelise with OpenMP" ON)
option(PB4U_SHARED "Build libpb4u as a shared library" ON)
option(PB4U_NATIVE "Compile for the host CPU (-march=native); off for portable binaries" OFF)
option(PB4U_FUZZ "Build the libFuzzer targets of the file readers (clang; tools/fuzz.sh)" OFF)
set(PB4U_SANITIZE "" CACHE STRING "Sanitizers for every target, e.g. address,undefined (tools/sanitize.sh)")

if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
list(APPEND CMAKE_MODULE_PATH "${CMAKE_CURRENT_SOURCE_DIR}/cmake")

# Inside a wheel build (scikit-build-core) the library is linked into the extension.
if(SKBUILD)
  set(PB4U_SHARED OFF)
  set(PB4U_BUILD_TESTS OFF)
endif()

include(GNUInstallDirs)
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY "${CMAKE_BINARY_DIR}/bin")
set(CMAKE_LIBRARY_OUTPUT_DIRECTORY "${CMAKE_BINARY_DIR}/lib")
set(CMAKE_ARCHIVE_OUTPUT_DIRECTORY "${CMAKE_BINARY_DIR}/lib")

include(Pb4uDependencies)
include(Pb4uWarnings)

add_subdirectory(cpp)
if(PB4U_BUILD_PYTHON)
  add_subdirectory(bindings)
endif()
if(PB4U_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
if(PB4U_FUZZ)
  add_subdirectory(tests/fuzz)
endif()

include(Pb4uInstall)

configure_file("${PROJECT_SOURCE_DIR}/include/pb4u/version.hpp.in"
               "${PROJECT_BINARY_DIR}/include/pb4u/version.hpp" @ONLY)

if(PB4U_SHARED)
  add_library(pb4u SHARED)
else()
  add_library(pb4u STATIC)
endif()
add_library(pb4u::pb4u ALIAS pb4u)

target_sources(pb4u PRIVATE
  body/load_skinned.cpp
  body/motion.cpp
  body/procedural.cpp
  body/skeleton.cpp
  contact/body_query.cpp
  contact/closest_point.cpp
  contact/swept_body.cpp
  core/threads.cpp
  physics/energy.cpp
  physics/cholesky.cpp
  physics/newton.cpp
  physics/block_descent.cpp
  engine/divergence.cpp
  engine/network.cpp
  engine/rollout.cpp
  sim/outputs.cpp
  sim/run_settings.cpp
  sim/runner.cpp
  sim/stats.cpp
  sim/stepper.cpp
  engine/simulator.cpp
  engine/stages.cpp
  engine/weights.cpp
  io/atomic_file.cpp
  io/obj_sequence.cpp
  io/pc2.cpp
  mesh/load.cpp
  mesh/ply.cpp
  mesh/validate.cpp
  mesh/weld.cpp
  mesh/obj_writer.cpp
  topology/topology.cpp
  scene/material.cpp
  scene/pins.cpp
  scene/scene.cpp
  topology/rest_geometry.cpp
)
target_include_directories(pb4u PUBLIC
  $<BUILD_INTERFACE:${PROJECT_SOURCE_DIR}/include>
  $<BUILD_INTERFACE:${PROJECT_BINARY_DIR}/include>
  $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_compile_features(pb4u PUBLIC cxx_std_17)
target_link_libraries(pb4u
  PUBLIC Eigen3::Eigen pb4u_arch
  PRIVATE assimp::assimp tinyobjloader::tinyobjloader nanoflann::nanoflann embree tomlplusplus::tomlplusplus HDF5::HDF5 ZLIB::ZLIB SuiteSparse::CHOLMOD
          $<BUILD_INTERFACE:pb4u_warnings>)
# Square roots without errno and floating-point operations without traps (nothing here reads
# errno or the floating-point exception flags): otherwise a possible errno store, or a division
# that only some lanes take, keeps the per-element loops that block descent runs in vector lanes
# scalar. Neither changes a computed value.
if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(pb4u PRIVATE -fno-math-errno -fno-trapping-math)
endif()
# Every GEMM runs inside the engine's own parallel regions; Eigen must not start threads of its own.
target_compile_definitions(pb4u PRIVATE EIGEN_DONT_PARALLELIZE)
if(PB4U_USE_OPENMP)
  target_link_libraries(pb4u PRIVATE OpenMP::OpenMP_CXX)
  target_compile_definitions(pb4u PRIVATE PB4U_WITH_OPENMP=1)
endif()
set_target_properties(pb4u PROPERTIES VERSION ${PROJECT_VERSION} SOVERSION ${PROJECT_VERSION_MAJOR}
                      OUTPUT_NAME pb4u)

if(PB4U_BUILD_TOOLS)
  add_executable(pb4u_sim cli/pb4u_sim.cpp)
  target_link_libraries(pb4u_sim PRIVATE pb4u::pb4u CLI11::CLI11 pb4u_warnings)
  # the source tree's assets, where a build-tree pb4u_sim finds the shipped weights
  target_compile_definitions(pb4u_sim PRIVATE PB4U_SOURCE_ASSETS="${PROJECT_SOURCE_DIR}/assets")
  set_target_properties(pb4u_sim PROPERTIES INSTALL_RPATH "$ORIGIN/../${CMAKE_INSTALL_LIBDIR}")
  if(NOT SKBUILD)
    install(TARGETS pb4u_sim RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
  endif()
endif()

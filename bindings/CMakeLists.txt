find_package(Python 3.9 REQUIRED COMPONENTS Interpreter Development.Module)
find_package(pybind11 2.10 CONFIG REQUIRED)

pybind11_add_module(pb4u_cpp
  module.cpp
  arrays.cpp
  body.cpp
  motion.cpp
  scene.cpp
  run.cpp
  weights.cpp
  energy.cpp
  newton.cpp
  simulator.cpp
  block_descent.cpp
  mesh.cpp
  topology.cpp
)
target_link_libraries(pb4u_cpp PRIVATE pb4u::pb4u pb4u_warnings)
# the runner's steppers (cpp/sim/stepper.hpp, internal to libpb4u): Simulator(refine=N) steps as pb4u_sim does
target_include_directories(pb4u_cpp PRIVATE "${PROJECT_SOURCE_DIR}/cpp/sim")
set_target_properties(pb4u_cpp PROPERTIES LIBRARY_OUTPUT_DIRECTORY "${CMAKE_BINARY_DIR}/python")
if(SKBUILD)
  install(TARGETS pb4u_cpp LIBRARY DESTINATION .)
endif()

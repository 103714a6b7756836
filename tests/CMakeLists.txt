include(Catch)

add_executable(pb4u_tests
  cpp/main.cpp
  cpp/atomic_file_test.cpp
  cpp/body_query_test.cpp
  cpp/engine_test.cpp
  cpp/energy_test.cpp
  cpp/newton_test.cpp
  cpp/block_descent_test.cpp
  cpp/swept_body_test.cpp
  cpp/mesh_test.cpp
  cpp/runner_test.cpp
  cpp/scene_test.cpp
  cpp/skeleton_test.cpp
  cpp/mesh_formats_test.cpp
  cpp/threads_test.cpp
  cpp/topology_test.cpp
  cpp/weights_test.cpp
)
target_link_libraries(pb4u_tests PRIVATE pb4u::pb4u Catch2::Catch2 assimp::assimp pb4u_warnings)
target_compile_definitions(pb4u_tests PRIVATE
  PB4U_SHARED_DATA_DIR="${PROJECT_SOURCE_DIR}/../shared/data"
  PB4U_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
catch_discover_tests(pb4u_tests EXTRA_ARGS --nthreads 2)

# A step allocates nothing after the first: this executable counts every malloc while one runs.
# (Not under AddressSanitizer, which owns malloc itself.)
if(NOT PB4U_SANITIZE MATCHES "address")
  add_executable(pb4u_alloc_test cpp/alloc_test.cpp)
  target_link_libraries(pb4u_alloc_test PRIVATE pb4u::pb4u)
  target_compile_definitions(pb4u_alloc_test PRIVATE PB4U_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
    PB4U_SHARED_DATA_DIR="${PROJECT_SOURCE_DIR}/../shared/data")
  add_test(NAME engine.no_allocation_per_step COMMAND pb4u_alloc_test)
endif()

# The example application: a separate C++ project that finds the installed package (pb4u::pb4u),
# simulates 10 frames and writes an OBJ.
add_test(NAME consumer.find_package
  COMMAND ${CMAKE_COMMAND}
    -DPB4U_BUILD_DIR=${PROJECT_BINARY_DIR}
    -DCONSUMER_SOURCE_DIR=${CMAKE_CURRENT_SOURCE_DIR}/consumer
    -DWORK_DIR=${CMAKE_CURRENT_BINARY_DIR}/consumer
    -DGARMENT=${PROJECT_SOURCE_DIR}/assets/shirt.obj
    -DBODY=${PROJECT_SOURCE_DIR}/assets/body.obj
    -DWEIGHTS=${PROJECT_SOURCE_DIR}/assets/pb4u_default.h5
    -P ${CMAKE_CURRENT_SOURCE_DIR}/consumer/run_consumer.cmake)
set_tests_properties(consumer.find_package PROPERTIES LABELS "install" TIMEOUT 600)

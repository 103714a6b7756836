include(Catch)

add_executable(pb4u_tests
  cpp/main.cpp
  cpp/atomic_file_test.cpp
  cpp/body_query_test.cpp
  cpp/mesh_test.cpp
  cpp/scene_test.cpp
  cpp/skeleton_test.cpp
  cpp/mesh_formats_test.cpp
  cpp/threads_test.cpp
  cpp/topology_test.cpp
  cpp/weights_test.cpp
)
target_link_libraries(pb4u_tests PRIVATE pb4u::pb4u Catch2::Catch2 assimp::assimp pb4u_warnings)
target_compile_definitions(pb4u_tests PRIVATE
  PB4U_SHARED_DATA_DIR="${PROJECT_SOURCE_DIR}/../shared/data")
catch_discover_tests(pb4u_tests EXTRA_ARGS --nthreads 2)

# A separate C++ project that finds the installed package and links pb4u::pb4u.
add_test(NAME consumer.find_package
  COMMAND ${CMAKE_COMMAND}
    -DPB4U_BUILD_DIR=${PROJECT_BINARY_DIR}
    -DCONSUMER_SOURCE_DIR=${CMAKE_CURRENT_SOURCE_DIR}/consumer
    -DWORK_DIR=${CMAKE_CURRENT_BINARY_DIR}/consumer
    -DMESH=${PROJECT_SOURCE_DIR}/tests/data/two_pieces.obj
    -P ${CMAKE_CURRENT_SOURCE_DIR}/consumer/run_consumer.cmake)
set_tests_properties(consumer.find_package PROPERTIES LABELS "install" TIMEOUT 600)

# An application outside the pb4u tree, built against an installed pb4u.
cmake_minimum_required(VERSION 3.20)
project(pb4u_example LANGUAGES C CXX)
find_package(pb4u 0.1 REQUIRED)
add_executable(pb4u_example main.cpp)
target_link_libraries(pb4u_example PRIVATE pb4u::pb4u)

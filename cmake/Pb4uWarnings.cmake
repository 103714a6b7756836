# Warnings live on an interface target that project targets link PRIVATE,
# so they never leak into consumers of the installed package.
add_library(pb4u_warnings INTERFACE)
if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(pb4u_warnings INTERFACE -Wall -Wextra -Wpedantic -Wshadow
                         -Wnon-virtual-dtor -Wconversion -Wno-sign-conversion)
elseif(MSVC)
  target_compile_options(pb4u_warnings INTERFACE /W4)
endif()

add_library(pb4u_arch INTERFACE)
if(PB4U_NATIVE AND CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(pb4u_arch INTERFACE -march=native)
endif()

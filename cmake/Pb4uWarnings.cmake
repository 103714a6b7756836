# Warnings live on an interface target that project targets link PRIVATE,
# so they never leak into consumers of the installed package.
add_library(pb4u_warnings INTERFACE)
if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(pb4u_warnings INTERFACE -Wall -Wextra -Wpedantic -Wshadow
                         -Wnon-virtual-dtor -Wconversion -Wno-sign-conversion)
  if(PB4U_NATIVE AND CMAKE_CXX_COMPILER_ID STREQUAL "GNU")
    # GCC 12 reports its own AVX-512 intrinsics (inlined through Eigen) as (maybe) uninitialised.
    target_compile_options(pb4u_warnings INTERFACE -Wno-maybe-uninitialized -Wno-uninitialized)
  endif()
elseif(MSVC)
  target_compile_options(pb4u_warnings INTERFACE /W4)
endif()

# The instruction set is part of the ABI of Eigen types (their alignment), so everything that
# includes pb4u's headers, consumers of the installed package too, is compiled for the same one.
add_library(pb4u_arch INTERFACE)
if(PB4U_NATIVE AND CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(pb4u_arch INTERFACE -march=native)
endif()

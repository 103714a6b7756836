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

# Sanitizers (tools/sanitize.sh, tools/fuzz.sh): PB4U_SANITIZE=address,undefined instruments
# everything built here, and consumers of that build too (a sanitized library needs its runtime).
if(PB4U_SANITIZE)
  if(NOT CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
    message(FATAL_ERROR "PB4U_SANITIZE needs GCC or Clang.")
  endif()
  target_compile_options(pb4u_arch INTERFACE -fsanitize=${PB4U_SANITIZE} -fno-omit-frame-pointer
                         -fno-sanitize-recover=all)
  target_link_options(pb4u_arch INTERFACE -fsanitize=${PB4U_SANITIZE})
endif()
if(PB4U_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
    message(FATAL_ERROR "PB4U_FUZZ needs clang (libFuzzer): CXX=clang++-14 CC=clang-14.")
  endif()
  target_compile_options(pb4u_arch INTERFACE -fsanitize=fuzzer-no-link)   # coverage for libFuzzer
endif()

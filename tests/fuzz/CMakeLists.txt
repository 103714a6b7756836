# libFuzzer targets for the readers of untrusted files (tools/fuzz.sh builds and runs them; clang only).
foreach(target mesh weights scene pc2)
  add_executable(pb4u_fuzz_${target} fuzz_${target}.cpp)
  target_link_libraries(pb4u_fuzz_${target} PRIVATE pb4u::pb4u)
  target_compile_options(pb4u_fuzz_${target} PRIVATE -fsanitize=fuzzer)
  target_link_options(pb4u_fuzz_${target} PRIVATE -fsanitize=fuzzer)
endforeach()

# Installs the pb4u build tree into a scratch prefix, builds tests/consumer against it with
# find_package(pb4u), runs the program and checks what it prints.
foreach(var PB4U_BUILD_DIR CONSUMER_SOURCE_DIR WORK_DIR MESH)
  if(NOT DEFINED ${var})
    message(FATAL_ERROR "run_consumer.cmake needs -D${var}=...")
  endif()
endforeach()

function(run)
  execute_process(COMMAND ${ARGN} RESULT_VARIABLE rc OUTPUT_VARIABLE out ERROR_VARIABLE err)
  if(NOT rc EQUAL 0)
    message(FATAL_ERROR "command failed (${rc}): ${ARGN}\n${out}\n${err}")
  endif()
  set(last_output "${out}" PARENT_SCOPE)
endfunction()

file(REMOVE_RECURSE "${WORK_DIR}")
set(prefix "${WORK_DIR}/prefix")
run(${CMAKE_COMMAND} --install "${PB4U_BUILD_DIR}" --prefix "${prefix}")
run(${CMAKE_COMMAND} -S "${CONSUMER_SOURCE_DIR}" -B "${WORK_DIR}/build" -DCMAKE_PREFIX_PATH=${prefix}
    -DCMAKE_BUILD_TYPE=Release)
run(${CMAKE_COMMAND} --build "${WORK_DIR}/build")
run("${WORK_DIR}/build/pb4u_consumer" "${MESH}")
if(NOT last_output MATCHES "vertices 8 faces 4 edges 10")
  message(FATAL_ERROR "unexpected output from the consumer: ${last_output}")
endif()
message(STATUS "consumer printed: ${last_output}")

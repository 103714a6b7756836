# install(EXPORT) with a package config, so another project can
#   find_package(pb4u) and link pb4u::pb4u.
include(CMakePackageConfigHelpers)
set(PB4U_CMAKE_DIR "${CMAKE_INSTALL_LIBDIR}/cmake/pb4u")

if(NOT SKBUILD)
  install(TARGETS pb4u pb4u_warnings pb4u_arch EXPORT pb4uTargets
          LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR}
          ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR}
          RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR}
          INCLUDES DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
  install(DIRECTORY include/pb4u DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
  install(FILES "${PROJECT_BINARY_DIR}/include/pb4u/version.hpp"
          DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/pb4u)
  install(EXPORT pb4uTargets NAMESPACE pb4u:: DESTINATION ${PB4U_CMAKE_DIR})
  configure_package_config_file(cmake/pb4uConfig.cmake.in
    "${PROJECT_BINARY_DIR}/pb4uConfig.cmake" INSTALL_DESTINATION ${PB4U_CMAKE_DIR})
  write_basic_package_version_file("${PROJECT_BINARY_DIR}/pb4uConfigVersion.cmake"
    COMPATIBILITY SameMinorVersion)
  install(FILES "${PROJECT_BINARY_DIR}/pb4uConfig.cmake" "${PROJECT_BINARY_DIR}/pb4uConfigVersion.cmake"
                "${PROJECT_SOURCE_DIR}/cmake/FindCHOLMOD.cmake"
          DESTINATION ${PB4U_CMAKE_DIR})
endif()

# Sample meshes, scenes and default weights: share/pb4u of an install, pb4u/data inside a wheel.
if(SKBUILD)
  set(PB4U_ASSET_DESTINATION "pb4u/data")
else()
  set(PB4U_ASSET_DESTINATION "${CMAKE_INSTALL_DATADIR}/pb4u")
endif()
install(DIRECTORY assets/ DESTINATION ${PB4U_ASSET_DESTINATION}
        FILES_MATCHING PATTERN "*.obj" PATTERN "*.h5" PATTERN "*.pc2" PATTERN "*.toml" PATTERN "*.json")

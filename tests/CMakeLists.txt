include(GoogleTest)

# calibd_add_tests(DIR <dir> LIBS <libs...> [PROPERTIES <ctest properties...>])
# Every <dir>/*_test.cpp becomes one test executable; its cases are discovered by CTest.
function(calibd_add_tests)
  cmake_parse_arguments(ARG "" "DIR" "LIBS;PROPERTIES" ${ARGN})
  file(GLOB sources CONFIGURE_DEPENDS ${ARG_DIR}/*_test.cpp)
  foreach(src ${sources})
    get_filename_component(name ${src} NAME_WE)
    get_filename_component(layer ${ARG_DIR} NAME)
    set(target ${layer}_${name})
    add_executable(${target} ${src})
    target_link_libraries(${target} PRIVATE ${ARG_LIBS} GTest::gtest GTest::gtest_main GTest::gmock)
    target_compile_definitions(${target} PRIVATE CALIBD_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
                               CALIBD_BINARY_DIR="${PROJECT_BINARY_DIR}")
    if(ARG_PROPERTIES)
      gtest_discover_tests(${target} TEST_PREFIX "${layer}." DISCOVERY_TIMEOUT 60
                           PROPERTIES ${ARG_PROPERTIES})
    else()
      gtest_discover_tests(${target} TEST_PREFIX "${layer}." DISCOVERY_TIMEOUT 60)
    endif()
  endforeach()
endfunction()

add_subdirectory(core)
add_subdirectory(tools)
add_subdirectory(drivers)
add_subdirectory(daemon)
add_subdirectory(systemd)

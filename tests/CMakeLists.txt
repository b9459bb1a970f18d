include(GoogleTest)

# calibd_add_tests(LABEL <unit|integration|slow> TIMEOUT <s> LIBS <libs...>
#                  TESTS <name...> [DIR <folder>] [PROPERTIES <ctest properties...>])
# Each <name>.cpp in DIR (default: the calling folder) becomes one test executable, <layer>_<name>, whose
# cases CTest discovers as <layer>.<Suite>.<Case>. Every case carries the LABEL (`ctest -L
# unit` is the quick loop: the pure tests, well under two minutes on two cores; integration
# starts programs, sockets or the fake camera; slow renders or calibrates at length) and the
# TIMEOUT in seconds, which bounds a hang, never a measurement.
# COST orders a run that has no timings of an earlier one (a fresh checkout, as CI's): CTest
# starts the costliest first, so the long tests run side by side and the short ones fill the
# end instead of one long test running alone at the end. (After a run, CTest's measured times
# take over.)
set(CALIBD_TEST_COST_slow 30)
set(CALIBD_TEST_COST_integration 10)
set(CALIBD_TEST_COST_unit 1)

function(calibd_add_tests)
  cmake_parse_arguments(ARG "" "LABEL;TIMEOUT;DIR;FILTER" "LIBS;TESTS;PROPERTIES" ${ARGN})
  if(NOT ARG_LABEL MATCHES "^(unit|integration|slow)$" OR NOT ARG_TIMEOUT)
    message(FATAL_ERROR "calibd_add_tests: LABEL (unit, integration or slow) and TIMEOUT are required")
  endif()
  if(NOT ARG_DIR)
    set(ARG_DIR ${CMAKE_CURRENT_SOURCE_DIR})
  endif()
  get_filename_component(layer ${ARG_DIR} NAME)
  foreach(name ${ARG_TESTS})
    set(target ${layer}_${name})
    add_executable(${target} ${ARG_DIR}/${name}.cpp)
    target_compile_options(${target} PRIVATE ${CALIBD_WARNINGS})
    target_include_directories(${target} PRIVATE ${PROJECT_SOURCE_DIR})
    target_link_libraries(${target} PRIVATE ${ARG_LIBS} GTest::gtest GTest::gtest_main GTest::gmock)
    # libstdc++ first: in C++20, GCC 12 instantiates std::string's members in every object
    # (weak), and the linker took the first archive member of ours defining one that libgtest
    # (built as C++17) needs: the replay source or the fake camera, and with them Aravis and
    # OpenCV's image codecs (139 libraries, GDAL's among them). A control server test loaded
    # 153 libraries (0.12 s per test case) where 8 serve.
    target_link_options(${target} PRIVATE "LINKER:--push-state,--no-as-needed,-lstdc++,--pop-state")
    target_compile_definitions(${target} PRIVATE CALIBD_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
                               CALIBD_BINARY_DIR="${PROJECT_BINARY_DIR}")
    if(ARG_FILTER)  # only the test cases matching this gtest filter are discovered
      set(filter TEST_FILTER ${ARG_FILTER})
    else()
      set(filter)
    endif()
    gtest_discover_tests(${target} TEST_PREFIX "${layer}." DISCOVERY_TIMEOUT 60 ${filter}
                         PROPERTIES LABELS ${ARG_LABEL} TIMEOUT ${ARG_TIMEOUT}
                         COST ${CALIBD_TEST_COST_${ARG_LABEL}} ${ARG_PROPERTIES})
  endforeach()
endfunction()

add_subdirectory(core)
add_subdirectory(tools)
add_subdirectory(drivers)
add_subdirectory(protocol)
add_subdirectory(runtime)
add_subdirectory(daemon)
add_subdirectory(commands)
add_subdirectory(ctl)
add_subdirectory(systemd)
add_subdirectory(package)

# Every C++ source is formatted as .clang-format says.
add_test(NAME style.ClangFormatClean COMMAND ${PROJECT_SOURCE_DIR}/tools/check_format.sh)
set_tests_properties(style.ClangFormatClean PROPERTIES LABELS unit TIMEOUT 300
                     COST ${CALIBD_TEST_COST_unit})

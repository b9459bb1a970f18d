# tools: the synthetic-data renderer (library used by tests and benchmarks) and its CLI.
file(GLOB CALIBD_RENDER_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/render/*.cpp)
if(CALIBD_RENDER_SOURCES)
  add_library(calibd_render STATIC ${CALIBD_RENDER_SOURCES})
  target_link_libraries(calibd_render PUBLIC calibd_core)
endif()
if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/render_views_main.cpp)
  add_executable(calibd_render_views render_views_main.cpp)
  target_link_libraries(calibd_render_views PRIVATE calibd_render)
endif()
if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/render_sequence_main.cpp)
  add_executable(calibd_render_sequence render_sequence_main.cpp)
  target_link_libraries(calibd_render_sequence PRIVATE calibd_render)
endif()

# Fuzz targets (libFuzzer + AddressSanitizer). Off by default; needs clang:
#   CXX=clang++ cmake -S . -B build-fuzz -DCALIBD_BUILD_FUZZ=ON -DCALIBD_BUILD_TESTS=OFF \
#       -DCALIBD_BUILD_BENCH=OFF && cmake --build build-fuzz --target control_protocol_fuzz
# The code under test is compiled into the target itself, so it is instrumented too.
option(CALIBD_BUILD_FUZZ "Build the libFuzzer targets (needs CXX=clang++)" OFF)
if(CALIBD_BUILD_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
    message(FATAL_ERROR "CALIBD_BUILD_FUZZ needs clang (CXX=clang++), not ${CMAKE_CXX_COMPILER_ID}")
  endif()
  add_executable(control_protocol_fuzz fuzz/control_protocol_fuzz.cpp
                 ${PROJECT_SOURCE_DIR}/protocol/control_protocol.cpp)
  target_include_directories(control_protocol_fuzz PRIVATE ${PROJECT_SOURCE_DIR})
  target_compile_options(control_protocol_fuzz PRIVATE -fsanitize=fuzzer,address,undefined -g -O1
                         -fno-omit-frame-pointer)
  target_link_options(control_protocol_fuzz PRIVATE -fsanitize=fuzzer,address,undefined)
  target_link_libraries(control_protocol_fuzz PRIVATE nlohmann_json::nlohmann_json)
  # The state directory's readers: the store and the codecs it checks files with are compiled
  # into the target (instrumented); the rest of core comes from calibd_core.
  add_executable(state_file_fuzz fuzz/state_file_fuzz.cpp
                 ${PROJECT_SOURCE_DIR}/daemon/state_store.cpp
                 ${PROJECT_SOURCE_DIR}/runtime/atomic_file.cpp
                 ${PROJECT_SOURCE_DIR}/core/calibration_document.cpp
                 ${PROJECT_SOURCE_DIR}/core/capture_scheduler.cpp)
  target_include_directories(state_file_fuzz PRIVATE ${PROJECT_SOURCE_DIR})
  target_compile_options(state_file_fuzz PRIVATE -fsanitize=fuzzer,address,undefined -g -O1
                         -fno-omit-frame-pointer)
  target_link_options(state_file_fuzz PRIVATE -fsanitize=fuzzer,address,undefined)
  target_link_libraries(state_file_fuzz PRIVATE calibd_core nlohmann_json::nlohmann_json)
endif()

# The daemon's request handling in every state (tools/fuzz/daemon_request_fuzz.cpp):
#   ... && cmake --build build-fuzz --target daemon_request_fuzz
# The daemon's sources are compiled into the target (instrumented, like the protocol above);
# core and drivers are linked as built.
if(CALIBD_BUILD_FUZZ)
  file(GLOB CALIBD_FUZZ_DAEMON_SOURCES CONFIGURE_DEPENDS ${PROJECT_SOURCE_DIR}/daemon/*.cpp)
  list(FILTER CALIBD_FUZZ_DAEMON_SOURCES EXCLUDE REGEX ".*_main\\.cpp$")
  add_executable(daemon_request_fuzz fuzz/daemon_request_fuzz.cpp ${CALIBD_FUZZ_DAEMON_SOURCES})
  target_include_directories(daemon_request_fuzz PRIVATE ${PROJECT_SOURCE_DIR})
  target_compile_definitions(daemon_request_fuzz PRIVATE CALIBD_VERSION="${PROJECT_VERSION}")
  target_compile_options(daemon_request_fuzz PRIVATE -fsanitize=fuzzer,address,undefined -g -O1
                         -fno-omit-frame-pointer)
  target_link_options(daemon_request_fuzz PRIVATE -fsanitize=fuzzer,address,undefined)
  target_link_libraries(daemon_request_fuzz PRIVATE calibd_core calibd_drivers spdlog::spdlog
                        PkgConfig::SYSTEMD Threads::Threads)
endif()

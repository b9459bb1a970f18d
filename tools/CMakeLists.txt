# tools: the synthetic-data renderer (library used by tests and benchmarks) and its CLI.
add_library(calibd_render STATIC
  render/board_renderer.cpp
  render/capture_experiment.cpp
  render/handheld_sequence.cpp
)
target_compile_options(calibd_render PRIVATE ${CALIBD_WARNINGS})
target_link_libraries(calibd_render PUBLIC calibd_core)
add_executable(calibd_render_views render_views_main.cpp)
target_compile_options(calibd_render_views PRIVATE ${CALIBD_WARNINGS})
target_link_libraries(calibd_render_views PRIVATE calibd_render)
add_executable(calibd_render_sequence render_sequence_main.cpp)
target_compile_options(calibd_render_sequence PRIVATE ${CALIBD_WARNINGS})
target_link_libraries(calibd_render_sequence PRIVATE calibd_render)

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
  get_target_property(CALIBD_FUZZ_DAEMON_SOURCES calibd_daemon SOURCES)
  list(TRANSFORM CALIBD_FUZZ_DAEMON_SOURCES PREPEND ${PROJECT_SOURCE_DIR}/daemon/)
  add_executable(daemon_request_fuzz fuzz/daemon_request_fuzz.cpp ${CALIBD_FUZZ_DAEMON_SOURCES}
                 ${PROJECT_SOURCE_DIR}/protocol/control_protocol.cpp
                 ${PROJECT_SOURCE_DIR}/runtime/atomic_file.cpp
                 ${PROJECT_SOURCE_DIR}/runtime/thread_pool.cpp)
  target_include_directories(daemon_request_fuzz PRIVATE ${PROJECT_SOURCE_DIR})
  target_compile_definitions(daemon_request_fuzz PRIVATE CALIBD_VERSION="${PROJECT_VERSION}")
  target_compile_options(daemon_request_fuzz PRIVATE -fsanitize=fuzzer,address,undefined -g -O1
                         -fno-omit-frame-pointer)
  target_link_options(daemon_request_fuzz PRIVATE -fsanitize=fuzzer,address,undefined)
  target_link_libraries(daemon_request_fuzz PRIVATE calibd_core calibd_drivers spdlog::spdlog
                        PkgConfig::SYSTEMD PkgConfig::MICROHTTPD PkgConfig::MOSQUITTO
                        calibd_operator_page Threads::Threads)
  # The HTTP server, fed one client's bytes over loopback (tools/fuzz/http_request_fuzz.cpp):
  #   ... && cmake --build build-fuzz --target http_request_fuzz
  add_executable(http_request_fuzz fuzz/http_request_fuzz.cpp
                 ${PROJECT_SOURCE_DIR}/daemon/http_server.cpp
                 ${PROJECT_SOURCE_DIR}/protocol/control_protocol.cpp)
  target_include_directories(http_request_fuzz PRIVATE ${PROJECT_SOURCE_DIR})
  target_compile_options(http_request_fuzz PRIVATE -fsanitize=fuzzer,address,undefined -g -O1
                         -fno-omit-frame-pointer)
  target_link_options(http_request_fuzz PRIVATE -fsanitize=fuzzer,address,undefined)
  target_link_libraries(http_request_fuzz PRIVATE nlohmann_json::nlohmann_json spdlog::spdlog
                        PkgConfig::MICROHTTPD Threads::Threads)
endif()

# daemon: `calibd run`, the long-running service for one camera. The only layer that owns
# threads, sockets, the state directory, logging and systemd notification. spdlog,
# libsystemd, libmicrohttpd and libmosquitto are used by .cpp files only (PRIVATE).
add_library(calibd_daemon STATIC
  acquisition.cpp
  assess_worker.cpp
  calibration_service.cpp
  calibration_worker.cpp
  capture_pipeline.cpp
  config.cpp
  control_server.cpp
  http_server.cpp
  live_view.cpp
  metrics.cpp
  mqtt_publisher.cpp
  mqtt_telemetry.cpp
  request_thread.cpp
  run_command.cpp
  service_events.cpp
  service_status.cpp
  state_store.cpp
  systemd_integration.cpp
  verification_runner.cpp
  write_queue.cpp
)
# The operator's page, compiled in from daemon/page/index.html.
add_custom_command(
  OUTPUT ${CMAKE_CURRENT_BINARY_DIR}/operator_page.cpp
  COMMAND ${CMAKE_COMMAND} -DINPUT=${CMAKE_CURRENT_SOURCE_DIR}/page/index.html
          -DOUTPUT=${CMAKE_CURRENT_BINARY_DIR}/operator_page.cpp
          -P ${CMAKE_CURRENT_SOURCE_DIR}/page/embed.cmake
  DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/page/index.html ${CMAKE_CURRENT_SOURCE_DIR}/page/embed.cmake
  COMMENT "Embedding the operator's page")
add_library(calibd_operator_page STATIC ${CMAKE_CURRENT_BINARY_DIR}/operator_page.cpp)
target_include_directories(calibd_operator_page PRIVATE ${PROJECT_SOURCE_DIR})
target_compile_options(calibd_daemon PRIVATE ${CALIBD_WARNINGS})
target_link_libraries(calibd_daemon PUBLIC calibd_core calibd_drivers calibd_protocol calibd_runtime
                      PRIVATE spdlog::spdlog PkgConfig::SYSTEMD PkgConfig::MICROHTTPD
                              PkgConfig::MOSQUITTO calibd_operator_page)
target_compile_definitions(calibd_daemon PRIVATE CALIBD_VERSION="${PROJECT_VERSION}")

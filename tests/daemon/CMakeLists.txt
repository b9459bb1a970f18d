set(libs calibd_daemon calibd_render spdlog::spdlog)
calibd_add_tests(LABEL unit TIMEOUT 300 LIBS ${libs} TESTS
  acquisition_test
  calibration_worker_test
  capture_pipeline_test
  config_test
  daemon_request_corpus_test
  live_view_test
  metrics_test
  mqtt_telemetry_test
  request_thread_test
  service_status_test
  state_file_corpus_test
  state_store_test
  verification_runner_test
  write_queue_test
)
calibd_add_tests(LABEL integration TIMEOUT 900 LIBS ${libs} PkgConfig::SYSTEMD TESTS
  calibration_service_input_test
  calibration_service_requests_test
  calibration_service_state_test
  control_server_test
  daemon_charuco_e2e_test
  daemon_e2e_test
  http_request_corpus_test
  http_server_test
  run_command_test
  state_store_crash_test
  systemd_integration_test
)

# Against a real Mosquitto broker on a free loopback port (tests/support/mqtt_broker.h).
calibd_add_tests(LABEL integration TIMEOUT 900 LIBS ${libs} PkgConfig::MOSQUITTO TESTS
  metrics_e2e_test
  mqtt_e2e_test
  mqtt_publisher_test
)

# `calibd run` against Aravis's fake GigE Vision camera on 127.0.0.1 (one fake at a time).
calibd_add_tests(LABEL integration TIMEOUT 900 DIR ${CMAKE_CURRENT_SOURCE_DIR}/fakecam
                 LIBS ${libs} TESTS daemon_fakecam_e2e_test PROPERTIES RESOURCE_LOCK fakecam)

# Benchmarks (Google Benchmark). Each bench/*_bench.cpp is one executable; run them by hand or
# with `cmake --build build --target bench` (see README for the figures).
set(benchmarks
  aravis_source_bench
  calibration_bench
  capture_accuracy_bench
  capture_scheduler_bench
  control_protocol_bench
  daemon_status_bench
  detection_bench
  qpso_bench
  service_latency_bench
)
set(libs calibd_core calibd_daemon calibd_render)
foreach(name ${benchmarks})
  add_executable(${name} ${name}.cpp)
  target_include_directories(${name} PRIVATE ${PROJECT_SOURCE_DIR})
  target_link_libraries(${name} PRIVATE ${libs} benchmark::benchmark)
  target_compile_definitions(${name} PRIVATE CALIBD_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
                             CALIBD_BINARY_DIR="${PROJECT_BINARY_DIR}")
endforeach()

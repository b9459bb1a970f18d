# commands: calibd's offline subcommands (calibrate, verify, report, export, probe, record,
# target)
# and the `calibd` program, whose `run` is the daemon (daemon/run_command.h). probe and record
# log through spdlog (PRIVATE).
add_library(calibd_commands STATIC
  arguments.cpp
  calibrate_command.cpp
  export_command.cpp
  image_folder.cpp
  probe_command.cpp
  record_command.cpp
  report_command.cpp
  target_command.cpp
  verify_command.cpp
)
target_compile_options(calibd_commands PRIVATE ${CALIBD_WARNINGS})
target_link_libraries(calibd_commands PUBLIC calibd_core calibd_drivers calibd_runtime
                      PRIVATE spdlog::spdlog)

add_executable(calibd calibd_main.cpp)
target_compile_options(calibd PRIVATE ${CALIBD_WARNINGS})
target_link_libraries(calibd PRIVATE calibd_commands calibd_daemon)
set_target_properties(calibd PROPERTIES RUNTIME_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/bin)
install(TARGETS calibd RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})

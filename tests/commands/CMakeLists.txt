# The offline subcommands, run as the calibd program on rendered and bundled images.
calibd_add_tests(LABEL integration TIMEOUT 900 LIBS calibd_commands calibd_render TESTS
  calibrate_command_test
  calibrate_replay_test
  export_command_test
  report_command_test
  result_round_trip_test
  target_command_test
  verify_command_test
)
calibd_add_tests(LABEL unit TIMEOUT 60 LIBS calibd_commands TESTS
  arguments_test
)

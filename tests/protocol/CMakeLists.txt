# The wire format alone (unit) and the client against a real control server (integration).
calibd_add_tests(LABEL unit TIMEOUT 120 LIBS calibd_protocol TESTS
  control_protocol_test
  control_protocol_corpus_test
  status_test
)
calibd_add_tests(LABEL integration TIMEOUT 300 LIBS calibd_protocol calibd_daemon TESTS
  control_client_test
)

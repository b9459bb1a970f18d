calibd_add_tests(LABEL unit TIMEOUT 120 LIBS calibd_runtime TESTS
  thread_pool_test
)

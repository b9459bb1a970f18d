# calibctl's parsing and formatting, and the calibctl program against a scripted server.
calibd_add_tests(LABEL unit TIMEOUT 300 LIBS calibd_ctl TESTS
  calibctl_test
)

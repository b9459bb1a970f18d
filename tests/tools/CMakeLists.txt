calibd_add_tests(LABEL unit TIMEOUT 300 LIBS calibd_render TESTS
  board_renderer_test
)

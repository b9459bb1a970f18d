calibd_add_tests(DIR ${CMAKE_CURRENT_SOURCE_DIR} LIBS calibd_daemon)

set(libs calibd_daemon)
if(TARGET calibd_render)
  list(APPEND libs calibd_render)
endif()
calibd_add_tests(DIR ${CMAKE_CURRENT_SOURCE_DIR} LIBS ${libs})

# `calibd run` against Aravis's fake GigE Vision camera on 127.0.0.1 (one fake at a time).
calibd_add_tests(DIR ${CMAKE_CURRENT_SOURCE_DIR}/fakecam LIBS ${libs}
                 PROPERTIES RESOURCE_LOCK fakecam)

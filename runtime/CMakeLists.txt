# runtime: what calibd's programs share at the process level: the thread pool (core's
# Executor, on threads) and atomic file writes. The exit status table is a header here.
add_library(calibd_runtime STATIC
  atomic_file.cpp
  thread_pool.cpp
  thread_priority.cpp
)
target_compile_options(calibd_runtime PRIVATE ${CALIBD_WARNINGS})
target_link_libraries(calibd_runtime PUBLIC calibd_core Threads::Threads)

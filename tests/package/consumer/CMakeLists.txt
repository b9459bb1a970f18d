# A program outside calibd's tree that uses the installed package: find_package(calibd) and
# calibd::core, nothing else of calibd's. Built and run by tests/package/consumer_test.sh.
cmake_minimum_required(VERSION 3.25)
project(calibd_consumer LANGUAGES CXX)
set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
find_package(calibd 0.1 REQUIRED)
add_executable(calibrate_folder calibrate_folder.cpp)
target_link_libraries(calibrate_folder PRIVATE calibd::core)

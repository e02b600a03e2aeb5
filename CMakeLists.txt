cmake_minimum_required(VERSION 3.18)
project(egoga VERSION 0.1.0 LANGUAGES CXX)

option(EGOGA_WITH_CUDA "Build the CUDA backend when a CUDA toolkit is found" ON)

add_subdirectory(cpp)

if(SKBUILD)
  # Python bindings (one file), built by scikit-build-core.
  find_package(Python 3.9 COMPONENTS Interpreter Development.Module REQUIRED)
  execute_process(
    COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir
    OUTPUT_STRIP_TRAILING_WHITESPACE OUTPUT_VARIABLE nanobind_ROOT)
  find_package(nanobind CONFIG REQUIRED)
  nanobind_add_module(_core NB_STATIC bindings/egoga_bindings.cpp)
  target_link_libraries(_core PRIVATE egoga_core)
  install(TARGETS _core LIBRARY DESTINATION egoga)
endif()

# The egoga C++17 core: no Python in here. Usable on its own: add_subdirectory(cpp) or, installed,
# find_package(egoga); either way the target is egoga::core.
cmake_minimum_required(VERSION 3.18)
project(egoga_core_standalone VERSION 0.1.0 LANGUAGES CXX)
option(EGOGA_WITH_CUDA "Build the CUDA backend when a CUDA toolkit is found" ON)
if(CMAKE_CURRENT_SOURCE_DIR STREQUAL CMAKE_SOURCE_DIR)
  set(EGOGA_TOP_LEVEL ON)
else()
  set(EGOGA_TOP_LEVEL OFF)
endif()
option(EGOGA_INSTALL "Install the core (headers, library, CMake package egoga)" ${EGOGA_TOP_LEVEL})

# A build type of our own only where we are the top-level project (not in a parent's cache).
if(EGOGA_TOP_LEVEL AND NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

add_library(egoga_core STATIC
  src/backend.cpp
  src/camera.cpp
  src/cpu_backend.cpp
  src/odometry.cpp)
target_include_directories(egoga_core PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
  $<INSTALL_INTERFACE:include>)
target_compile_features(egoga_core PUBLIC cxx_std_17)
set_target_properties(egoga_core PROPERTIES POSITION_INDEPENDENT_CODE ON EXPORT_NAME core)
add_library(egoga::core ALIAS egoga_core)

# Host and device must round alike: no contraction of a*b+c into FMA on the host either.
if(CMAKE_CXX_COMPILER_ID MATCHES "GNU|Clang")
  target_compile_options(egoga_core PRIVATE
    $<$<COMPILE_LANGUAGE:CXX>:-Wall -Wextra -Wpedantic -Wshadow -Wconversion -Wno-sign-conversion -ffp-contract=off>)
  target_compile_options(egoga_core INTERFACE $<$<COMPILE_LANGUAGE:CXX>:-ffp-contract=off>)
endif()

find_package(OpenMP COMPONENTS CXX)
if(OpenMP_CXX_FOUND)
  target_link_libraries(egoga_core PUBLIC OpenMP::OpenMP_CXX)
  target_compile_definitions(egoga_core PRIVATE EGOGA_HAVE_OPENMP=1)
else()
  message(STATUS "egoga: OpenMP not found, the CPU backend runs single-threaded")
endif()

# Optional CUDA backend: switches itself off with a message when no toolkit is found.
if(EGOGA_WITH_CUDA)
  include(CheckLanguage)
  check_language(CUDA)
  if(CMAKE_CUDA_COMPILER)
    if(NOT DEFINED CMAKE_CUDA_ARCHITECTURES)
      # Turing, Ampere, Ada, Hopper (sm_90), plus PTX of the newest for later chips.
      set(CMAKE_CUDA_ARCHITECTURES "75-real;80-real;86-real;89-real;90")
    endif()
    enable_language(CUDA)
    find_package(CUDAToolkit REQUIRED)
    message(STATUS "egoga: CUDA backend ON (nvcc ${CMAKE_CUDA_COMPILER_VERSION}, archs ${CMAKE_CUDA_ARCHITECTURES})")
    add_library(egoga_cuda STATIC cuda/cuda_backend.cu)
    target_include_directories(egoga_cuda PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/include ${CMAKE_CURRENT_SOURCE_DIR}/src)
    target_compile_features(egoga_cuda PRIVATE cxx_std_17)
    set_target_properties(egoga_cuda PROPERTIES POSITION_INDEPENDENT_CODE ON CUDA_STANDARD 17)
    # --fmad=false: the device rounds a*b+c like the host (see egoga/hd.hpp).
    target_compile_options(egoga_cuda PRIVATE $<$<COMPILE_LANGUAGE:CUDA>:--fmad=false -Xcompiler=-ffp-contract=off -lineinfo>)
    target_link_libraries(egoga_cuda PRIVATE CUDA::cudart_static)
    set_target_properties(egoga_cuda PROPERTIES EXPORT_NAME cuda_backend)
    set(EGOGA_HAVE_CUDA_BACKEND ON)
    target_compile_definitions(egoga_core PRIVATE EGOGA_WITH_CUDA=1)
    target_link_libraries(egoga_core PRIVATE egoga_cuda)
  else()
    message(STATUS "egoga: no CUDA toolkit found, building the CPU backend only")
  endif()
else()
  message(STATUS "egoga: CUDA backend disabled (EGOGA_WITH_CUDA=OFF)")
endif()

# Standalone C++ test of the core (no Python): cmake -S cpp -B build -DEGOGA_BUILD_TESTS=ON.
option(EGOGA_BUILD_TESTS "Build the C++ core test" OFF)
if(EGOGA_BUILD_TESTS)
  enable_testing()
  add_executable(egoga_core_test tests/test_core.cpp)
  target_link_libraries(egoga_core_test PRIVATE egoga_core)
  if(EGOGA_HAVE_CUDA_BACKEND)
    # Its CUDA part (run where a device is usable) calls the runtime itself: the same static runtime as
    # the backend's, so an error it leaves is one the backend sees.
    target_link_libraries(egoga_core_test PRIVATE CUDA::cudart_static)
    target_compile_definitions(egoga_core_test PRIVATE EGOGA_TEST_CUDA=1)
  endif()
  add_test(NAME egoga_core_test COMMAND egoga_core_test)
endif()

# Install the core for other CMake projects: headers in include/egoga, the static library (and, built
# with CUDA, its CUDA backend, which the core links), and the package egoga (find_package(egoga)
# gives egoga::core, finding OpenMP and the CUDA toolkit where the build used them).
if(EGOGA_INSTALL AND NOT SKBUILD)
  include(GNUInstallDirs)
  include(CMakePackageConfigHelpers)
  set(egoga_targets egoga_core)
  if(EGOGA_HAVE_CUDA_BACKEND)
    list(APPEND egoga_targets egoga_cuda)
  endif()
  install(TARGETS ${egoga_targets} EXPORT egogaTargets ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR})
  install(DIRECTORY include/egoga DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
  set(EGOGA_CONFIG_DIR ${CMAKE_INSTALL_LIBDIR}/cmake/egoga)
  install(EXPORT egogaTargets NAMESPACE egoga:: DESTINATION ${EGOGA_CONFIG_DIR})
  set(EGOGA_NEEDS_OPENMP ${OpenMP_CXX_FOUND})
  set(EGOGA_NEEDS_CUDA ${EGOGA_HAVE_CUDA_BACKEND})
  configure_package_config_file(egogaConfig.cmake.in ${CMAKE_CURRENT_BINARY_DIR}/egogaConfig.cmake
                                INSTALL_DESTINATION ${EGOGA_CONFIG_DIR})
  write_basic_package_version_file(${CMAKE_CURRENT_BINARY_DIR}/egogaConfigVersion.cmake
                                   VERSION ${PROJECT_VERSION} COMPATIBILITY SameMinorVersion)
  install(FILES ${CMAKE_CURRENT_BINARY_DIR}/egogaConfig.cmake ${CMAKE_CURRENT_BINARY_DIR}/egogaConfigVersion.cmake
          DESTINATION ${EGOGA_CONFIG_DIR})
endif()

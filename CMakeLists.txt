cmake_minimum_required(VERSION 3.18)
project(defom VERSION 0.1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)

find_program(CCACHE_PROGRAM ccache)
if(CCACHE_PROGRAM)
  set(CMAKE_CXX_COMPILER_LAUNCHER ${CCACHE_PROGRAM})
endif()

option(DEFOM_BUILD_TESTS "Build the unit tests" ON)
option(DEFOM_BUILD_BENCHMARKS "Build the Google Benchmark binaries" OFF)
option(DEFOM_BUILD_FUZZERS "Build the libFuzzer harnesses in fuzz/ (clang only; scripts/fuzz.sh)" OFF)

find_package(Torch REQUIRED)
find_package(OpenCV REQUIRED COMPONENTS core imgproc imgcodecs calib3d)
find_package(yaml-cpp REQUIRED)
find_package(CLI11 REQUIRED)
find_package(nlohmann_json REQUIRED)
find_package(Threads REQUIRED)
# Our own kernels (correlation lookups, fused norm+ReLU) use at::parallel_for, an inline
# template that runs serially unless the calling code is compiled with OpenMP (LibTorch's
# ParallelOpenMP.h): with it they share LibTorch's libgomp thread pool.
find_package(OpenMP REQUIRED COMPONENTS CXX)

# Warnings for our own code only (LibTorch headers are included as SYSTEM).
set(DEFOM_WARNINGS -Wall -Wextra)

# The library is split by area so each part compiles (and its tests build) on its own;
# `defom` is the one target everything else links: it carries all of them.
#   defomlib_base   torch-free core: configuration, file formats, utilities, stereo geometry,
#                   the pictures of disparities and errors (viz/)
#   defomlib_io     checkpoints and tensor files (LibTorch)
#   defomlib_models / defomlib_data / defomlib_infer / defomlib_eval / defomlib_train
#   defomlib_synth  torch-free: the synthetic Scene Flow set and camera rig (defom_synth, tests)
#   defomlib_run    each binary's flags and workflow (src/run/; apps/*.cpp call it), with the
#                   quickstart demo's and the benchmarks' work
function(defom_library name)
  set(srcs)
  foreach(pattern ${ARGN})
    file(GLOB found CONFIGURE_DEPENDS ${CMAKE_SOURCE_DIR}/src/${pattern})
    list(APPEND srcs ${found})
  endforeach()
  if(NOT srcs)
    message(FATAL_ERROR "defom_library(${name}): no source matches ${ARGN}")
  endif()
  add_library(${name} STATIC ${srcs})
  target_include_directories(${name} PUBLIC ${CMAKE_SOURCE_DIR}/src)
  target_compile_options(${name} PRIVATE ${DEFOM_WARNINGS})
  set_target_properties(${name} PROPERTIES POSITION_INDEPENDENT_CODE ON)
endfunction()

defom_library(defomlib_base util/*.cpp io/config*.cpp io/dataset_registry.cpp io/formats*.cpp
              geometry/*.cpp viz/*.cpp)
target_include_directories(defomlib_base SYSTEM PUBLIC ${OpenCV_INCLUDE_DIRS})
target_link_libraries(defomlib_base PUBLIC ${OpenCV_LIBS} yaml-cpp nlohmann_json::nlohmann_json Threads::Threads CLI11::CLI11)

defom_library(defomlib_io io/checkpoint*.cpp io/pickle*.cpp io/unpickler*.cpp io/torch_zip*.cpp)
target_include_directories(defomlib_io SYSTEM PUBLIC ${TORCH_INCLUDE_DIRS})
target_link_libraries(defomlib_io PUBLIC defomlib_base ${TORCH_LIBRARIES})

defom_library(defomlib_models models/*.cpp models/kernels/*.cpp)
target_link_libraries(defomlib_models PUBLIC defomlib_io OpenMP::OpenMP_CXX)
# The Winograd tile transforms, compiled once per instruction-set level and chosen at run time
# (models/kernels/winograd_transforms.h); elsewhere than x86-64 both files hold the generic code.
if(CMAKE_SYSTEM_PROCESSOR MATCHES "x86_64|AMD64|amd64")
  set_source_files_properties(${CMAKE_SOURCE_DIR}/src/models/kernels/winograd_transforms_avx2.cpp
                              PROPERTIES COMPILE_OPTIONS "-mavx2;-mfma")
  set_source_files_properties(${CMAKE_SOURCE_DIR}/src/models/kernels/winograd_transforms_avx512.cpp
    PROPERTIES COMPILE_OPTIONS "-mavx512f;-mavx512bw;-mavx512vl;-mavx512dq;-mavx2;-mfma")
endif()
# oneDNN's sgemm for the Winograd products (models/kernels/winograd_conv.cpp): the libdnnl that
# LibTorch links (Debian's libdnnl2, a dependency of libtorch-dev); ATen's bmm without it.
find_library(DEFOM_DNNL_LIBRARY NAMES dnnl libdnnl.so.2)
if(DEFOM_DNNL_LIBRARY)
  target_link_libraries(defomlib_models PRIVATE ${DEFOM_DNNL_LIBRARY})
  target_compile_definitions(defomlib_models PUBLIC DEFOM_HAVE_DNNL_SGEMM=1)
else()
  message(STATUS "oneDNN (libdnnl) not found: the Winograd products run on ATen's bmm")
endif()

# The libraries follow the folders' includes: data reads files (io) into tensors and includes no
# model; infer runs the model (and colourises through viz/, in defomlib_base); eval runs the
# Predictor on the datasets.
defom_library(defomlib_data data/*.cpp)
target_link_libraries(defomlib_data PUBLIC defomlib_io)

defom_library(defomlib_infer infer/*.cpp)
target_link_libraries(defomlib_infer PUBLIC defomlib_models)

defom_library(defomlib_eval eval/*.cpp)
target_link_libraries(defomlib_eval PUBLIC defomlib_infer defomlib_data)

defom_library(defomlib_train train/*.cpp)
target_link_libraries(defomlib_train PUBLIC defomlib_eval)
# train/distributed.cpp uses c10d's Gloo process group, shipped in libtorch_cpu; its header
# declares it only under USE_C10D_GLOO and includes <gloo/...> (Debian's libgloo-dev).
target_compile_definitions(defomlib_train PRIVATE USE_C10D_GLOO USE_DISTRIBUTED)

# The synthetic set is written with the file formats and the camera geometry alone (no LibTorch).
defom_library(defomlib_synth synth/*.cpp)
target_link_libraries(defomlib_synth PUBLIC defomlib_base)

# src/run/: each binary's workflow (inference, evaluation, the two sweeps, benchmarks, demo) and
# flags (run::App, io/config_cli) over the libraries above.
defom_library(defomlib_run run/*.cpp)
target_link_libraries(defomlib_run PUBLIC defomlib_train defomlib_synth)

add_library(defom INTERFACE)
target_link_libraries(defom INTERFACE defomlib_run)

# Thin binaries: each calls its run::<tool>_main (src/run/mains.h).
foreach(app defom_train defom_eval defom_infer defom_bench defom_synth defom_demo defom_sweep)
  add_executable(${app} apps/${app}.cpp)
  target_link_libraries(${app} PRIVATE defom CLI11::CLI11)
  target_compile_options(${app} PRIVATE ${DEFOM_WARNINGS})
endforeach()

if(DEFOM_BUILD_BENCHMARKS)
  find_package(benchmark REQUIRED)
  add_executable(bench_loader benchmarks/bench_loader.cpp)
  target_link_libraries(bench_loader PRIVATE defom benchmark::benchmark)
  target_compile_options(bench_loader PRIVATE ${DEFOM_WARNINGS})
endif()

if(DEFOM_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()

if(DEFOM_BUILD_FUZZERS)
  add_subdirectory(fuzz)
endif()

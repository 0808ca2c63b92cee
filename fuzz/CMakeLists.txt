# libFuzzer harnesses for every parser (issue #10). Built only with -DDEFOM_BUILD_FUZZERS=ON and
# clang; scripts/fuzz.sh configures build-fuzz, builds them and runs each for N executions.
#
# Sanitizers: our own sources are recompiled here with -fsanitize=fuzzer-no-link plus
# DEFOM_FUZZ_SANITIZERS (default address,undefined), so coverage feedback and ASan/UBSan cover
# exactly our code. LibTorch, OpenCV, yaml-cpp and the codecs are Debian's prebuilt (gcc) libraries:
# ASan still intercepts their malloc/free, but their code is neither instrumented nor checked.
if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  message(FATAL_ERROR "DEFOM_BUILD_FUZZERS needs clang (libFuzzer): configure with "
                      "-DCMAKE_CXX_COMPILER=clang++ (scripts/fuzz.sh does)")
endif()

set(DEFOM_FUZZ_SANITIZERS "address,undefined" CACHE STRING "sanitizers for the fuzz builds")
set(DEFOM_FUZZ_FLAGS -fsanitize=${DEFOM_FUZZ_SANITIZERS} -fno-sanitize-recover=all
                     -fno-omit-frame-pointer -g)

# Our sources, instrumented: this build directory only fuzzes, so the main build's libraries
# themselves (their one definition in ../CMakeLists.txt) get the fuzzing flags.
function(defom_fuzz_instrument)
  foreach(target ${ARGN})
    target_compile_options(${target} PRIVATE -fsanitize=fuzzer-no-link ${DEFOM_FUZZ_FLAGS})
  endforeach()
endfunction()
defom_fuzz_instrument(defomlib_base defomlib_io)

# The ground-truth decoders only (datasets_decode + its helpers): torch-free, unlike the rest of
# defomlib_data.
defom_library(defomfuzz_data data/datasets_decode.cpp data/datasets_util.cpp)
target_link_libraries(defomfuzz_data PUBLIC defomlib_base)
defom_fuzz_instrument(defomfuzz_data)

# defom_fuzzer(NAME LIB): fuzz/NAME.cpp -> build-fuzz/fuzz/NAME.
function(defom_fuzzer name lib)
  add_executable(${name} ${CMAKE_CURRENT_SOURCE_DIR}/${name}.cpp)
  target_link_libraries(${name} PRIVATE ${lib})
  target_include_directories(${name} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
  target_compile_options(${name} PRIVATE ${DEFOM_WARNINGS} -fsanitize=fuzzer ${DEFOM_FUZZ_FLAGS})
  target_link_options(${name} PRIVATE -fsanitize=fuzzer ${DEFOM_FUZZ_FLAGS})
  list(APPEND DEFOM_FUZZERS ${name})
  set(DEFOM_FUZZERS ${DEFOM_FUZZERS} PARENT_SCOPE)
endfunction()

defom_fuzzer(fuzz_pfm defomlib_base)
defom_fuzzer(fuzz_png_disparity defomlib_base)
defom_fuzzer(fuzz_config defomlib_base)
defom_fuzzer(fuzz_dataset_decode defomfuzz_data)
defom_fuzzer(fuzz_checkpoint_zip defomlib_io)
defom_fuzzer(fuzz_checkpoint_pickle defomlib_io)
add_custom_target(fuzzers DEPENDS ${DEFOM_FUZZERS})

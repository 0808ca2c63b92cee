find_package(GTest REQUIRED)
include(GoogleTest)

# Where the golden tensors recorded from the reference live (../shared/golden beside the
# checkout; DEFOM_GOLDEN_DIR in the environment overrides it). Tests that need them skip with a
# message when the folder is absent, and fail instead when DEFOM_REQUIRE_GOLDEN=1 (.ci/run).
get_filename_component(DEFOM_GOLDEN_DIR "${CMAKE_SOURCE_DIR}/../shared/golden" ABSOLUTE)

# defom_test(NAME LIB GLOB...): one executable per area. Torch-free tests link only
# defomlib_base so they build in seconds.
function(defom_test name lib)
  set(srcs)
  foreach(pattern ${ARGN})
    file(GLOB found CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/${pattern})
    list(APPEND srcs ${found})
  endforeach()
  if(NOT srcs)
    return()
  endif()
  add_executable(${name} ${srcs} ${CMAKE_CURRENT_SOURCE_DIR}/test_main.cpp)
  target_link_libraries(${name} PRIVATE ${lib} GTest::gtest)
  target_include_directories(${name} PRIVATE ${CMAKE_CURRENT_SOURCE_DIR})
  target_compile_definitions(${name} PRIVATE
    DEFOM_GOLDEN_DIR="${DEFOM_GOLDEN_DIR}"
    DEFOM_SOURCE_DIR="${CMAKE_SOURCE_DIR}"
    DEFOM_BINARY_DIR="${CMAKE_BINARY_DIR}")
  target_compile_options(${name} PRIVATE ${DEFOM_WARNINGS})
  gtest_discover_tests(${name} DISCOVERY_TIMEOUT 120 PROPERTIES TIMEOUT 900)
endfunction()

defom_test(test_base defomlib_base util/*.cpp io/test_config*.cpp io/test_formats*.cpp geometry/*.cpp
           viz/*.cpp)
defom_test(test_io defomlib_io io/test_checkpoint*.cpp io/test_tensor*.cpp)
defom_test(test_models defomlib_models models/*.cpp)
defom_test(test_data defomlib_data data/*.cpp)
defom_test(test_eval defomlib_eval eval/*.cpp)
defom_test(test_train defomlib_train train/*.cpp)
defom_test(test_infer defomlib_eval infer/*.cpp)
defom_test(test_synth defomlib_synth synth/*.cpp)
defom_test(test_run defomlib_run run/*.cpp)
# The synthetic set is read back with the Scene Flow readers; the training tests train on it, and
# train/test_finetune_custom.cpp scores the fine-tuned weights with defom_eval's run_evaluation.
if(TARGET test_synth)
  target_link_libraries(test_synth PRIVATE defomlib_data)
endif()
if(TARGET test_train)
  target_link_libraries(test_train PRIVATE defomlib_synth defomlib_run)
endif()

# train/test_kill_during_checkpoint.cpp and train/test_sweep_cli.cpp run the real defom_train and
# defom_sweep binaries.
if(TARGET test_train)
  add_dependencies(test_train defom_train defom_sweep)
endif()

# The golden skip helper end to end (tests/golden_dir.h): a real parity test with the folder
# pointing nowhere skips, and fails when DEFOM_REQUIRE_GOLDEN is set.
if(TARGET test_models)
  set(golden_probe $<TARGET_FILE:test_models> --gtest_filter=InputPadder.MatchesReferenceVectors)
  set(no_golden "DEFOM_GOLDEN_DIR=${CMAKE_BINARY_DIR}/no-golden-here")
  add_test(NAME GoldenMissing.Skips COMMAND ${golden_probe})
  set_tests_properties(GoldenMissing.Skips PROPERTIES
    ENVIRONMENT "${no_golden};DEFOM_REQUIRE_GOLDEN=0"
    PASS_REGULAR_EXPRESSION "\\[  SKIPPED \\] InputPadder.MatchesReferenceVectors")
  add_test(NAME GoldenMissing.FailsWhenRequired COMMAND ${golden_probe})
  set_tests_properties(GoldenMissing.FailsWhenRequired PROPERTIES
    ENVIRONMENT "${no_golden};DEFOM_REQUIRE_GOLDEN=1"
    PASS_REGULAR_EXPRESSION "\\[  FAILED  \\] InputPadder.MatchesReferenceVectors")
endif()

# DEFOM_KERNELS (models/cpu_features.h) as a user sets it: a choice this CPU runs is taken, one
# it cannot run (avx512 on an AVX2 host) or an unknown one is refused naming the variable.
if(TARGET test_models)
  foreach(choice aten generic avx512 avx1024)
    add_test(NAME CpuFeatures.Environment.${choice}
             COMMAND $<TARGET_FILE:test_models> --gtest_filter=CpuFeatures.EnvironmentSetsTheChoice)
    set_tests_properties(CpuFeatures.Environment.${choice} PROPERTIES
      ENVIRONMENT "DEFOM_KERNELS=${choice}"
      PASS_REGULAR_EXPRESSION "DEFOM_KERNELS='${choice}'.*\\[  PASSED  \\] 1 test")
  endforeach()
  # oneDNN held to AVX2 (how docs/performance.md measures an AVX2 host's ratios on an AVX-512
  # one): the process decides as on AVX2, and refuses bf16 on an AVX-512 CPU (oneDNN would fail).
  add_test(NAME CpuFeatures.OneDnnHeldToAvx2
           COMMAND $<TARGET_FILE:test_models>
                   --gtest_filter=CpuFeatures.HostLevelMatchesProcCpuinfo:Runtime.RefusesBf16WhereOneDnnIsHeldBelowIt)
  set_tests_properties(CpuFeatures.OneDnnHeldToAvx2 PROPERTIES
    ENVIRONMENT "ONEDNN_MAX_CPU_ISA=AVX2"
    PASS_REGULAR_EXPRESSION "host: avx2 .*\\[  PASSED  \\] 2 tests")
endif()

# tests/apps/: every binary run as a process (defom_eval, defom_infer, defom_bench, defom_synth,
# defom_demo, defom_sweep; defom_train makes their checkpoints) on tiny data. Torch-free itself:
# it looks at what the binaries wrote through defomlib_base's readers.
defom_test(test_apps defomlib_base apps/*.cpp)
if(TARGET test_apps)
  add_dependencies(test_apps defom_eval defom_infer defom_bench defom_synth defom_demo defom_sweep
                   defom_train)
endif()

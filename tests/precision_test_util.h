// The skip of a bf16 test in a process that cannot run bf16 (models::bf16_held_out: oneDNN held
// below avx512_core on an AVX-512 CPU, where LibTorch still sends bf16 convolutions to it).
#pragma once

#include <gtest/gtest.h>

#include "models/runtime.h"

#define DEFOM_SKIP_WHERE_BF16_CANNOT_RUN()                                                  \
  do {                                                                                      \
    if (defom::models::bf16_held_out())                                                     \
      GTEST_SKIP() << "oneDNN is held below avx512_core (ONEDNN_MAX_CPU_ISA): bf16 cannot " \
                      "run here";                                                           \
  } while (0)

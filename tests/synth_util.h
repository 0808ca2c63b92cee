// A small synthetic stereo set for tests (synth/synth.h): 64x128 pairs with procedural textures
// (fast, no dependency on opencv-doc), written under `out`.
#pragma once

#include <string>

#include "synth/synth.h"

namespace defom::testing {

inline synth::SynthOptions small_synth(const std::string& out, int train, int test,
                                      float max_disp = 24,
                                      const std::string& layout = "sceneflow") {
  synth::SynthOptions o;
  o.out = out;
  o.train = train;
  o.test = test;
  o.height = 64;
  o.width = 128;
  o.max_disp = max_disp;
  o.texture_dir = "";
  o.layout = layout;
  return o;
}

}  // namespace defom::testing

// defom_synth (apps/defom_synth.cpp calls synth_main): a synthetic stereo set with exact ground
// truth in the Scene Flow layout (src/synth/synth.h), readable by the Scene Flow readers,
// augmentation and evaluation unchanged.
#include <CLI/CLI.hpp>
#include <cstdio>
#include <iostream>
#include <string>

#include "synth/synth.h"
#include "run/app.h"
#include "run/mains.h"

namespace defom::run {

namespace {

// What defom_synth's flags set.
struct SynthFlags {
  synth::SynthOptions o;
  std::string size = "256x512";
  bool no_photometric = false, no_final = false, no_photos = false, check = false, dry_run = false;
  SynthFlags() { o.out = "datasets/Synthetic"; }
};

void add_synth_flags(CLI::App& app, SynthFlags& f) {
  app.add_option("--out", f.o.out, "output folder (the Scene Flow root)")->capture_default_str();
  app.add_option("--train", f.o.train,
                 "training pairs (FlyingThings3D TRAIN + Monkaa + Driving; 0 or >= 3)")
      ->capture_default_str()
      ->check(CLI::NonNegativeNumber);
  app.add_option("--test", f.o.test, "FlyingThings3D TEST pairs")
      ->capture_default_str()
      ->check(CLI::NonNegativeNumber);
  app.add_option("--monkaa", f.o.monkaa,
                 "of --train, pairs written as Monkaa (default: 10%, >= 1)");
  app.add_option("--driving", f.o.driving,
                 "of --train, pairs written as Driving (default: 10%, >= 1)");
  app.add_option("--size", f.size, "image size HxW")->capture_default_str();
  app.add_option("--seed", f.o.seed, "random seed")->capture_default_str();
  app.add_option("--max-disp", f.o.max_disp, "every disparity lies in (0, max-disp)")
      ->capture_default_str();
  app.add_option("--disp-shift", f.o.disp_shift,
                 "raise each scene's disparities by a random shift in [0, disp-shift) px, the "
                 "scene laid out below max-disp - shift (near scenes without a far background)")
      ->capture_default_str();
  app.add_option("--objects-min", f.o.min_objects, "fewest objects per FlyingThings3D scene")
      ->capture_default_str();
  app.add_option("--objects-max", f.o.max_objects, "most objects per FlyingThings3D scene")
      ->capture_default_str();
  app.add_option("--threads", f.o.threads, "worker threads (0: all cores)")->capture_default_str();
  app.add_option("--textures", f.o.texture_dir,
                 "folder of photographs used as textures (missing: procedural only)")
      ->capture_default_str();
  app.add_flag("--no-photos", f.no_photos, "procedural textures only");
  app.add_flag("--no-photometric", f.no_photometric,
               "no gain/bias/gamma/noise differences between the views");
  app.add_flag("--no-final", f.no_final,
               "write no frames_finalpass (make_sceneflow with pass \"\" and things need it)");
  app.add_flag("--overwrite", f.o.overwrite, "replace an earlier defom_synth output in --out");
  app.add_option("--layout", f.o.layout,
                 "sceneflow (the Scene Flow tree) | list (<out>/{train,test}/{left,right,"
                 "disparity}/ with the list files <out>/train.txt and test.txt of a custom "
                 "dataset, data.custom.<name>.list; the same scenes, final pass)")
      ->capture_default_str()
      ->check(CLI::IsMember({"sceneflow", "list"}));
  app.add_flag("--rig", f.o.rig,
               "also write the TEST pairs as a raw calibrated camera takes them: <out>/rig/ "
               "(rig.yml, raw/{left,right}/<k>.png, disparity/ and depth/<k>.pfm of the "
               "rectified left view), for defom_infer --calib");
  app.add_flag("--check", f.check,
               "write nothing: exit 0 when --out already holds a complete set made with these "
               "options (its defom_synth.json), else print the first difference and exit 3");
  app.add_flag("--dry-run", f.dry_run,
               "write nothing: check the options and print how many pairs of each part would be "
               "written where");
}

// --dry-run, --check, or the generation; the summary line on stdout.
int run_synth(SynthFlags& f) {
  int h = 0, w = 0;
  char tail = 0;
  if (std::sscanf(f.size.c_str(), "%dx%d%c", &h, &w, &tail) != 2) {
    throw std::invalid_argument("--size must be HxW, e.g. 256x512 (got '" + f.size + "')");
  }
  f.o.height = h;
  f.o.width = w;
  f.o.photometric = !f.no_photometric;
  f.o.final_pass = !f.no_final;
  if (f.no_photos) f.o.texture_dir.clear();
  if (f.dry_run) {
    const defom::synth::SynthCounts n = defom::synth::synthetic_counts(f.o);
    std::cout << "defom_synth: would write " << n.things_train + n.monkaa + n.driving
              << " training pairs (" << n.things_train << " FlyingThings3D TRAIN, " << n.monkaa
              << " Monkaa, " << n.driving << " Driving) and " << n.things_test << " TEST pairs of "
              << h << "x" << w << " to " << f.o.out << " (" << f.o.layout << " layout"
              << (f.o.rig ? ", with the raw rig" : "") << ")\n";
    return 0;
  }
  if (f.check) {
    const std::string why = defom::synth::synthetic_output_difference(f.o);
    std::cout << "defom_synth: " << (why.empty() ? f.o.out + " is up to date" : why) << "\n";
    return why.empty() ? 0 : 3;
  }
  const defom::synth::SynthReport r = defom::synth::generate_synthetic(f.o, &std::cerr);
  const int total = r.things_train + r.monkaa + r.driving + r.things_test;
  if (f.o.layout == "list") {
    std::cout << "defom_synth: wrote " << total << " pairs (" << r.out
              << "/train.txt: " << r.things_train + r.monkaa + r.driving << ", " << r.out
              << "/test.txt: " << r.things_test << "; " << r.files << " files)\n  disparity range ["
              << r.min_disp << ", " << r.max_disp << "] px, " << r.seconds << " s\n";
    return 0;
  }
  std::cout << "defom_synth: wrote " << total << " pairs (" << r.things_train
            << " FlyingThings3D TRAIN, " << r.monkaa << " Monkaa, " << r.driving << " Driving, "
            << r.things_test << " FlyingThings3D TEST; " << r.files << " files) to " << r.out
            << "\n  disparity range [" << r.min_disp << ", " << r.max_disp << "] px, " << r.textures
            << " photographs as textures, " << r.seconds << " s ("
            << (r.seconds > 0 ? total / r.seconds : 0.0) << " pairs/s)\n";
  return 0;
}

}  // namespace

int synth_main(int argc, char** argv) {
  App a(
      "defom_synth",
      "defom_synth: synthetic stereo pairs with exact ground truth, written as a Scene Flow tree\n"
      "(FlyingThings3D TRAIN/TEST, Monkaa, Driving; clean + final pass; PFM disparity of both\n"
      "views). Point data.roots.sceneflow at --out to train (sceneflow) or evaluate (things).",
      "  defom_synth --out datasets/Synthetic --train 400 --test 40 --size 96x192\n"
      "  defom_synth --layout list --out datasets/myrig --train 200 --test 20 --dry-run",
      /*takes_config=*/false);
  SynthFlags f;
  add_synth_flags(a.cli(), f);
  return a.run(argc, argv, [&] { return run_synth(f); });
}

}  // namespace defom::run

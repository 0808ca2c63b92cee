// The tools, one function each (apps/<tool>.cpp calls it): each registers its flags on a
// run::App, parses them and runs its workflow; the return value is the exit status.
#pragma once

namespace defom::run {

int bench_main(int argc, char** argv);  // defom_bench: forward, training step, loader timings
int demo_main(int argc, char** argv);   // defom_demo: the quickstart's table and pictures
int eval_main(int argc, char** argv);   // defom_eval: protocols, submissions, DAv2, sweeps
int infer_main(int argc, char** argv);  // defom_infer: disparity, depth and clouds of pairs
int sweep_main(int argc, char** argv);  // defom_sweep: train and evaluate every variant
int synth_main(int argc, char** argv);  // defom_synth: the synthetic Scene Flow set
int train_main(int argc, char** argv);  // defom_train: the reference recipe, distributed too

}  // namespace defom::run

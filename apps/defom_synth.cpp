// defom_synth: see src/run/synth_main.cpp.
#include "run/mains.h"

int main(int argc, char** argv) { return defom::run::synth_main(argc, argv); }

// defom_sweep: see src/run/sweep_main.cpp.
#include "run/mains.h"

int main(int argc, char** argv) { return defom::run::sweep_main(argc, argv); }

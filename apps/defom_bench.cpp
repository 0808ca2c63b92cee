// defom_bench: see src/run/bench_main.cpp.
#include "run/mains.h"

int main(int argc, char** argv) { return defom::run::bench_main(argc, argv); }

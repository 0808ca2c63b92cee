// defom_demo: see src/run/demo_main.cpp.
#include "run/mains.h"

int main(int argc, char** argv) { return defom::run::demo_main(argc, argv); }

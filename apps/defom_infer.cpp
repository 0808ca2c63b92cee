// defom_infer: see src/run/infer_main.cpp.
#include "run/mains.h"

int main(int argc, char** argv) { return defom::run::infer_main(argc, argv); }

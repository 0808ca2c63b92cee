// defom_eval: see src/run/eval_main.cpp.
#include "run/mains.h"

int main(int argc, char** argv) { return defom::run::eval_main(argc, argv); }

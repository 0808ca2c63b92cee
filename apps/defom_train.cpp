// defom_train: see src/run/train_main.cpp.
#include "run/mains.h"

int main(int argc, char** argv) { return defom::run::train_main(argc, argv); }

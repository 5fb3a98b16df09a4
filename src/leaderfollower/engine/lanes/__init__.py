"""The ensemble engine's compiled lanes, by concern: their tables' layout (``layout``), LLVM
intrinsics (``intrinsics``), OpenBLAS's summation orders (``openblas``), the vector field in lanes
(``field``), the workspaces (``workspace``), the run queue's compiled side (``claims``), the stages
and output samples (``samples``) and the stepper (``stepper``). The Python side, and the engine's
description, is :mod:`leaderfollower.engine.ensemble`."""

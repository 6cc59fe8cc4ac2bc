"""The numerics the stages share, from arrays to arrays (no I/O, no config objects): the
Q-space grid (:mod:`.grid`), the conservative lookup of successors (:mod:`.lookup`), the
greatest fixed point over row blocks and its executors (:mod:`.blocks`), the comparison of two
models' sets (:mod:`.comparison`) and the particle swarm (:mod:`.pso`)."""

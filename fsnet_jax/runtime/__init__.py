"""CPU runtime: how the package's programs run on the host, apart from what they compute.

- `cpu_memory`: keeping freed memory mapped and running JAX's CPU computations inline.
- `xla_options`: XLA compiler options and flags for the CPU (libraries, fast compiles).
- `worker_pools`: spawned worker processes that never outlive their command.
- `simd`: LLVM vector intrinsics for numba kernels.
- `score_maps`, `epipolar_kernel`: the host kernels of FSNet's epipolar attention (numba).
- `scoring_backend`: FSNetScorer's backend policy (epipolar kernel, Winograd, CPU update rows).
- `host_scoring`: FSNetScorer's threaded pipeline through the host kernels.

Submodules are not imported here: importing one does not pull in the others' dependencies.
"""

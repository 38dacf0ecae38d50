"""Running a controller on a system: options, the loop, the kernels and engines, the kernel cache, results."""

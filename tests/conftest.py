"""The suite's process settings, made before anything imports numpy.

numpy picks its SIMD kernels at import by the CPU: on a CPU with AVX-512 its array
sin, cos, exp, ... take AVX-512 loops whose last bits differ from the AVX2 ones. The
measured scenarios (sensor noise, start-up identification, the selector's decisions)
carry such a difference into figures that tests/test_baseline.py compares to 1e-9:
seen on an AMD EPYC with AVX-512, 22 of the 26 measured baselines off (by up to 10 %
on one metric) until numpy's AVX-512 dispatch was turned off. The suite (and every
process it starts, which inherits the environment) therefore runs numpy's AVX2 paths
on every x86 machine; a variable set by the caller is kept. Runs outside the suite use
whatever numpy picks (figures then agree to round-off and its amplification, not to
the bit).
"""
import os
import sys

assert "numpy" not in sys.modules, "tests/conftest.py must run before numpy is imported"
os.environ.setdefault("NPY_DISABLE_CPU_FEATURES",
                      "X86_V4 AVX512_ICL AVX512_SPR AVX512F AVX512CD AVX512_SKX AVX512_CLX AVX512_CNL")

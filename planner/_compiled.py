"""The planner's compiled loops (``planner/_loops.cpp``, built by setup.py when the package is
installed), or None in a source tree that was not built: each loop's Python reference then stands
in (the same results, several times slower), and tests/test_plan.py fails until it is built."""

try:
    from . import _loops as loops
except ImportError:
    loops = None

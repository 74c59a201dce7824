"""rrbench: benchmarking redundancy-resolution methods of redundant manipulators."""

__version__ = "0.1.0"

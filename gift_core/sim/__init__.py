"""Benchmarks behind one interface. See base.py for the contract and registry.py for names."""

from gift_core.sim.registry import BENCHMARKS, get_benchmark, make_env

__all__ = ["BENCHMARKS", "get_benchmark", "make_env"]

"""Benchmark commands: ``python -m cramp.bench {env,expert,train,shield,crowd,policy,model} ...``.

Benchmarks are commands, not timed tests: they print (and optionally write) markdown tables
whose figures are recorded in ``docs/performance.md``.
"""

"""bevmod's benchmarks: run each from the repository root as `python -m benchmarks.NAME` (tools) or
`python -m benchmarks.studies.NAME` (finished studies, each written up in docs/experiments.md).
"""

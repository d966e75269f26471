"""One-off measurements and probes: each module says which BENCHMARKS.md section it feeds."""

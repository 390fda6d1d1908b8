"""Benchmarks behind ``hybrid bench``; see ``docs/performance.md`` for recorded results."""

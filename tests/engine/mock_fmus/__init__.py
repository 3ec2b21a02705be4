"""Small FMUs with known answers for the master's algorithm tests (built with pythonfmu)."""

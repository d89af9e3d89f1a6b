"""The paper's experiments: sweeps of strategies x seeds (x granularities) and their report."""
